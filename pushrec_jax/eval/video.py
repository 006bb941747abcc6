"""Pictures of a `live.LiveRobot`: its scene decorated with what the controller sees (the
capture point, the CoM, the footsteps, the capture step's target), rendered headless with
`mujoco.Renderer` (EGL or OSMesa: `MUJOCO_GL` set before MuJoCo is imported), the overlay
written on each frame, frames to a GIF (Pillow) or an MP4 (imageio-ffmpeg).

`record` plays a script on one robot or several side by side (the same pushes, other
tables) and writes the video; for a given script the frames are the same on every run.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import mujoco
import numpy as np

from pushrec_jax.deploy import export
from pushrec_jax.eval import live

VIDEO_SUFFIXES = (".gif", ".mp4")
# Colours of the scene's marks (RGBA).
CAPTURE_RGBA = (0.9, 0.1, 0.1, 0.9)     # ξ, the instantaneous capture point
COM_RGBA = (1.0, 1.0, 1.0, 0.9)         # the CoM on the floor
TARGET_RGBA = (0.8, 0.1, 0.8, 0.7)      # where the capture step lands
FOOT_RGBA = (0.2, 0.4, 1.0, 0.35)       # the feet now
LANDING_RGBA = (0.1, 0.8, 0.2, 0.5)     # the next landing


def camera(robot: live.LiveRobot, follow: bool = False, distance: float = 1.1,
           azimuth: float = 140.0, elevation: float = -18.0) -> mujoco.MjvCamera:
    """A camera on the robot's start (`follow`: one that follows the torso; a still one
    keeps a GIF small, its background the same from frame to frame)."""
    cam = mujoco.MjvCamera()
    if follow:
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        cam.trackbodyid = robot.spec.torso_body_id
    else:
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = (0.0, 0.0, 0.6 * robot.spec.torso_height_m)
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    return cam


def _add(scn: mujoco.MjvScene, kind, size, pos, rgba, yaw: float = 0.0) -> None:
    if scn.ngeom >= scn.maxgeom:
        return
    c, s = math.cos(yaw), math.sin(yaw)
    mat = np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])
    mujoco.mjv_initGeom(scn.geoms[scn.ngeom], kind, np.asarray(size, np.float64),
                        np.asarray(pos, np.float64), mat, np.asarray(rgba, np.float32))
    scn.ngeom += 1


def decorate(scn: mujoco.MjvScene, ov: live.Overlay, foot_size_m) -> None:
    """Add the overlay's marks to `scn` (a renderer's or the viewer's `user_scn`): discs on
    the floor for ξ, the CoM and the capture step's target, flat boxes for the feet now and
    the next landing."""
    z = 0.002
    disc = mujoco.mjtGeom.mjGEOM_CYLINDER
    box = mujoco.mjtGeom.mjGEOM_BOX
    half = np.array([foot_size_m[0] / 2, foot_size_m[1] / 2, 0.001])
    for k, (x, y, yaw) in enumerate(ov.footsteps):
        rgba = FOOT_RGBA if k < 2 else LANDING_RGBA
        _add(scn, box, half, (x, y, z), rgba, yaw)
    _add(scn, disc, (0.012, 0.002, 0), (*ov.com, z + 0.002), COM_RGBA)
    _add(scn, disc, (0.016, 0.003, 0), (*ov.capture_point, z + 0.003), CAPTURE_RGBA)
    if ov.step_target is not None:
        _add(scn, disc, (0.02, 0.002, 0), (*ov.step_target, z + 0.001), TARGET_RGBA)


def _font(size: int):
    from PIL import ImageFont   # boundary: Pillow comes with matplotlib, needed only here
    try:
        return ImageFont.load_default(size=size)
    except TypeError:            # Pillow < 10.1: one size
        return ImageFont.load_default()


def draw_text(img: np.ndarray, lines: list[tuple[str, str]], title: str | None = None
              ) -> np.ndarray:
    """The overlay's lines on a dark box in the frame's top-left corner (`title` above
    them, larger)."""
    from PIL import Image, ImageDraw   # boundary: as _font
    h = img.shape[0]
    small, big = max(9, h // 34), max(11, h // 22)
    im = Image.fromarray(img)
    draw = ImageDraw.Draw(im, "RGBA")
    rows = ([(title, big)] if title else []) + [(f"{a}: {b}", small) for a, b in lines]
    font = {small: _font(small), big: _font(big)}
    width = max(draw.textlength(t, font=font[s]) for t, s in rows) + 10
    height = sum(s + 3 for _, s in rows) + 8
    draw.rectangle([0, 0, width, height], fill=(0, 0, 0, 140))
    y = 4
    for text, size in rows:
        draw.text((5, y), text, fill=(255, 255, 255, 255), font=font[size])
        y += size + 3
    return np.asarray(im)


class Frames:
    """A renderer for one robot: `frame()` is its picture now, marks and text on it."""

    def __init__(self, robot: live.LiveRobot, width: int, height: int,
                 text: str = "full", title: str | None = None, follow: bool = False):
        self.robot, self.text, self.title = robot, text, title
        self.renderer = mujoco.Renderer(robot.model, height, width)
        self.cam = camera(robot, follow)
        self.opt = mujoco.MjvOption()
        self.foot = robot.spec.foot_size_m

    def frame(self) -> np.ndarray:
        r = self.renderer
        r.update_scene(self.robot.data, self.cam, self.opt)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            r.scene.flags[flag] = 0              # fewer colours: a smaller video
        ov = self.robot.overlay()
        decorate(r.scene, ov, self.foot)
        img = r.render()
        if self.text == "full":
            return draw_text(img, live.overlay_lines(ov), self.title)
        lines = [("robot", "FELL" if ov.fell else "up"), ("WS", ov.ws),
                 ("PS_step", "on" if ov.ps_step else "off")]
        return draw_text(img, lines, self.title)

    def close(self) -> None:
        self.renderer.close()


def write_video(frames: list[np.ndarray], path: str | os.PathLike, fps: float) -> None:
    """GIF (Pillow, an adaptive palette, looping) or MP4 (H.264 through imageio-ffmpeg's
    ffmpeg) by the suffix of `path`."""
    path = Path(path)
    if path.suffix == ".gif":
        from PIL import Image   # boundary: as _font
        ims = [Image.fromarray(f).quantize(colors=64, method=Image.Quantize.MEDIANCUT,
                                           dither=Image.Dither.NONE) for f in frames]
        ims[0].save(path, format="GIF", save_all=True, append_images=ims[1:], loop=0,
                    duration=int(round(1000 / fps)), optimize=True, disposal=1)
        return
    import imageio_ffmpeg   # boundary: the MP4 encoder, needed only for .mp4
    h, w = frames[0].shape[:2]
    writer = imageio_ffmpeg.write_frames(str(path), (w, h), fps=fps, codec="libx264",
                                         pix_fmt_out="yuv420p", quality=7,
                                         macro_block_size=1, output_params=["-f", "mp4"],
                                         ffmpeg_log_level="error")
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(f))
    writer.close()


def record(robots: list[live.LiveRobot], script: list[tuple[float, live.Action]],
           seconds: float, path, width: int = 480, height: int = 360, fps: float = 25.0,
           titles: list[str] | None = None, text: str = "full", follow: bool = False
           ) -> dict:
    """Play `script` on every robot (the same actions at the same times) for `seconds`,
    render them side by side at `fps` and write `path` (.gif or .mp4; atomically: an
    earlier file there stays whole until the new one is). Returns what it
    cost: frames, seconds simulated, wall seconds of simulation and of rendering."""
    if len({r.dt for r in robots}) != 1:
        raise live.ScriptError("the robots side by side must run one control rate")
    titles = titles or [None] * len(robots)
    views, out, pending = [], [], list(script)
    sim_s = render_s = 0.0
    try:
        for r, t in zip(robots, titles):
            views.append(Frames(r, width, height, text, t, follow))
        for k in range(int(round(seconds * fps))):
            t0 = time.perf_counter()
            while robots[0].time_s < k / fps - 1e-9:      # the robots tick together
                while pending and pending[0][0] <= robots[0].time_s + 1e-9:
                    act = pending.pop(0)[1]
                    for r in robots:
                        r.apply(act)
                for r in robots:
                    r.tick()
            t1 = time.perf_counter()
            out.append(np.hstack([v.frame() for v in views]))
            t2 = time.perf_counter()
            sim_s, render_s = sim_s + t1 - t0, render_s + t2 - t1
    finally:
        for v in views:
            v.close()
    t0 = time.perf_counter()
    export.replace_atomic(path, lambda tmp: write_video(out, tmp, fps))
    return {"frames": len(out), "seconds": seconds, "fps": fps,
            "size": [int(out[0].shape[1]), int(out[0].shape[0])],
            "wall_s_simulate": round(sim_s, 2), "wall_s_render": round(render_s, 2),
            "wall_s_encode": round(time.perf_counter() - t0, 2)}
