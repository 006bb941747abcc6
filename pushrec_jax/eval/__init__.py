"""Scoring tables: named tables, the same trials in MuJoCo C (evaluate), and figures."""
