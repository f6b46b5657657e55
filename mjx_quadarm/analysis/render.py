"""A flight rendered with MuJoCo's own renderer: ``quadarm render`` (``render_run``, ``render_frames``).

It draws a ``quadarm run`` folder (``timeseries.parquet`` at 100 Hz and ``metrics.parquet``): each
frame puts the recorded 10-DOF state into the plant's MJCF (``q10_to_mj``: the tendon plant's
payload at the cable's end; the model plant is drawn on the rigid plant's MJCF, the same bodies;
the user's MJCF plant on its own file, rebuilt from the run's ``plant.json``),
with the reference path (thin grey) and the payload's trace so far (orange) drawn into the scene.
Several folders side by side (``render_run(folders=[a, b])``) share one camera and one clock, so
pd against mcg/coop is one picture. Offscreen: ``MUJOCO_GL`` is ``egl`` unless set (EGL runs on a
GPU or, through Mesa, on a CPU; ``osmesa`` where EGL is missing). GIF through Pillow; MP4 (H.264)
as well through ``imageio`` and the ffmpeg binary of ``imageio-ffmpeg`` where they are installed
(``pip install -e ".[video]"``; the ``test`` extra brings them, so CI writes and reads one).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.loop.columns import Q_NAMES



def _mujoco():
    """MuJoCo with an offscreen OpenGL backend: ``MUJOCO_GL`` must be set before MuJoCo's GL context
    module is first imported (``quadarm`` sets ``egl`` where it starts; so does tests/conftest.py)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    return mujoco


def _renderer(mujoco, m, height, width, max_geom):
    try:
        return mujoco.Renderer(m, height, width, max_geom=max_geom)
    except Exception as e:  # noqa: BLE001 (MuJoCo's FatalError and GL errors: one line, not a traceback)
        backend = os.environ.get("MUJOCO_GL", "glfw")
        raise SpecError(f"render: no OpenGL context ({type(e).__name__}; MUJOCO_GL={backend}): set MUJOCO_GL=egl "
                        f"(or osmesa) before MuJoCo is imported, and install libEGL (Mesa) if it is missing") from None


def _read(folder: Path):
    folder = Path(folder)
    try:
        ts = pd.read_parquet(folder / "timeseries.parquet")
        row = pd.read_parquet(folder / "metrics.parquet").iloc[0]
    except (OSError, ValueError) as e:
        raise SpecError(f"dir: {folder} is not a quadarm run folder (timeseries.parquet, metrics.parquet): {e}") from None
    return ts, row


def _plant_for(row, folder: Path):
    """The MJX plant whose MJCF draws the row's vehicle (the model plant on the rigid one's; the
    user's MJCF plant from the config file its run recorded in ``plant.json``)."""
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.plant.registry import make_plant
    from mjx_quadarm.sweep.one_run import read_plant_file

    kind = str(row["plant"])
    params = nominal_params(float(row["m_p"]), float(row["l_p"]))
    if kind in ("tendon", "rigid", "model"):
        return make_plant("rigid" if kind == "model" else kind, params), params
    try:
        recorded = read_plant_file(folder)
    except (OSError, ValueError, KeyError) as e:
        raise SpecError(f"dir: {folder}'s plant.json does not build its plant ({str(e).splitlines()[0]})") from None
    if recorded is None or recorded[0] != kind:
        raise SpecError(f"dir: rendering a {kind!r} plant is not supported without its run's plant.json (quadarm run "
                        f"writes it)")
    plant = make_plant(kind, params, config=recorded[1])
    if not hasattr(plant, "mj_model") or not hasattr(plant, "q10_to_mj"):
        raise SpecError(f"dir: rendering a {kind!r} plant is not supported (it has no MJCF to draw)")
    return plant, params


def _qpos(plant, params, q):
    import jax
    import jax.numpy as jnp

    f32 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), params)
    to_mj = jax.jit(jax.vmap(lambda qq: plant.q10_to_mj(f32, qq, jnp.zeros_like(qq))[0]))
    return np.asarray(to_mj(jnp.asarray(q, jnp.float32)), np.float64)


def _add_polyline(mujoco, scene, points, rgba, width):
    for a, b in zip(points[:-1], points[1:]):
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9),
                            np.asarray(rgba, np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, np.asarray(a, float), np.asarray(b, float))
        scene.ngeom += 1


def _add_ground(mujoco, scene, z: float, center):
    """A grey floor under the flight (the plants' MJCF has none: they fly without contacts)."""
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_PLANE, np.array([12.0, 12.0, 0.1]),
                        np.array([float(center[0]), float(center[1]), z]), np.eye(3).ravel(),
                        np.array([0.42, 0.45, 0.42, 1.0], np.float32))
    scene.ngeom += 1


def render_frames(folders, fps: float = 25.0, width: int = 480, height: int = 360, max_frames: int | None = None,
                  trace_points: int = 120):
    """Frames (uint8, ``(n, height, width * len(folders), 3)``) of the run folders side by side, at ``fps``."""
    mujoco = _mujoco()
    runs = []
    for f in folders:
        ts, row = _read(f)
        plant, params = _plant_for(row, Path(f))
        runs.append((ts, row, plant, _qpos(plant, params, ts[list(Q_NAMES)].to_numpy())))
    t_end = min(float(ts["t"].iloc[-1]) for ts, *_ in runs)
    times = np.arange(0.0, t_end + 1e-9, 1.0 / fps)
    if max_frames is not None:
        times = times[:max_frames]
    cam = mujoco.MjvCamera()  # follows the vehicle: the arm and the swing stay in view
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = 3.6, 125.0, -8.0
    opt = mujoco.MjvOption()
    sky = np.linspace([200, 215, 235], [120, 140, 170], height).astype(np.uint8)[:, None, :]
    frames = np.zeros((len(times), height, width * len(runs), 3), np.uint8)
    for k, (ts, row, plant, qpos) in enumerate(runs):
        m = plant.mj_model
        m.vis.headlight.ambient[:] = 0.45
        m.vis.headlight.diffuse[:] = 0.6
        d = mujoco.MjData(m)
        t = ts["t"].to_numpy()
        ref = ts[["x_ref", "y_ref", "z_ref"]].to_numpy()
        pay = ts[["x_payload", "y_payload", "z_payload"]].to_numpy()
        with _renderer(mujoco, m, height, width, m.ngeom + 2 * trace_points + 400) as r:
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            for i, ti in enumerate(times):
                j = int(np.clip(np.searchsorted(t, ti), 0, len(t) - 1))
                d.qpos[:] = qpos[j]
                mujoco.mj_forward(m, d)
                cam.lookat[:] = (qpos[j][0:3] + pay[j]) / 2
                r.update_scene(d, camera=cam, scene_option=opt)
                _add_ground(mujoco, r.scene, z=float(min(ref[:, 2].min(), pay[:, 2].min())) - 0.5, center=cam.lookat)
                _add_polyline(mujoco, r.scene, ref[:: max(len(ref) // 200, 1)], (0.55, 0.55, 0.55, 1), 0.006)
                _add_polyline(mujoco, r.scene, pay[max(j - trace_points, 0):j + 1:2], (0.95, 0.55, 0.1, 1), 0.01)
                img = r.render()
                background = (img == 0).all(axis=2)  # nothing drawn there: the sky
                img[background] = np.broadcast_to(sky, img.shape)[background]
                frames[i, :, k * width:(k + 1) * width] = img
    labels = [_label(row) for _, row, *_ in runs]
    _caption(frames, times, labels, width)
    return frames, labels


def _label(row) -> str:
    from mjx_quadarm.analysis.plots import variant

    k = float(row["k_coup"]) if str(row["mode"]) not in ("none", "") else None
    where = f", row {int(row['row'])}, seed {int(row['seed'])}" if "replayed_from" in row else ""  # a sweep's row
    return f"{variant(str(row['controller']), str(row['mode']), k)} ({row['plant']} plant{where})"


def _caption(frames, times, labels, width):
    """Each panel's controller and the time, written into the frames."""
    from PIL import Image, ImageDraw

    for i, t in enumerate(times):
        img = Image.fromarray(frames[i])
        draw = ImageDraw.Draw(img)
        for k, lab in enumerate(labels):
            draw.text((k * width + 8, 6), lab, fill=(20, 20, 20))
            draw.text((k * width + 8, 20), f"t = {t:5.1f} s", fill=(20, 20, 20))
        frames[i] = np.asarray(img)


def write_gif(frames, path: Path, fps: float):
    from PIL import Image

    images = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.MEDIANCUT) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0,
                   optimize=True)


def video_writer_available() -> bool:
    """Whether MP4s can be written: imageio and its ffmpeg binary (``pip install -e ".[video]"``)."""
    try:
        import imageio.v3  # noqa: F401
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return False
    return True


def write_mp4(frames, path: Path, fps: float):
    """H.264 (yuv420p, which needs even sizes: an odd row or column is repeated) through imageio's ffmpeg."""
    import imageio.v3 as iio

    frames = np.asarray(frames)
    pad = ((0, 0), (0, frames.shape[1] % 2), (0, frames.shape[2] % 2), (0, 0))
    if any(p[1] for p in pad):
        frames = np.pad(frames, pad, mode="edge")
    with warnings.catch_warnings():  # JAX warns at every fork; imageio's is a fork-exec of ffmpeg, which is safe
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        iio.imwrite(path, frames, fps=fps, codec="libx264", macro_block_size=1, plugin="FFMPEG")


def render_run(folders, out: str | Path, fps: float = 25.0, width: int = 480, height: int = 360,
               max_frames: int | None = None, name: str = "flight") -> list[Path]:
    """Python API of ``quadarm render``: the run folders side by side into the folder ``out`` as
    ``NAME.gif``, ``NAME.mp4`` (where imageio and its ffmpeg are installed: the ``video`` extra) and
    its middle frame as ``NAME.png``; returns the paths written."""
    from PIL import Image

    folders = [Path(f) for f in ([folders] if isinstance(folders, (str, Path)) else folders)]
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{name}.gif"
    frames, _ = render_frames(folders, fps, width, height, max_frames)
    write_gif(frames, out, fps)
    paths = [out]
    Image.fromarray(frames[len(frames) // 2]).save(out.with_suffix(".png"))
    paths.append(out.with_suffix(".png"))
    if video_writer_available():
        write_mp4(frames, out.with_suffix(".mp4"), fps)
        paths.append(out.with_suffix(".mp4"))
    return paths


def render_rows(folder: str | Path, rows, out: str | Path, **options) -> list[Path]:
    """Rows of a sweep folder flown again (``sweep.replay.replay_row``: their Monte-Carlo vehicles,
    noise and gains, as the sweep flew them) into ``out/rows/row-N`` and drawn side by side by
    ``render_run`` (``options``: its fps, size, frames, name); returns the paths it wrote."""
    from mjx_quadarm.sweep.replay import replay_row

    out = Path(out)
    runs = [replay_row(folder, row, out / "rows" / f"row-{row}") for row in rows]
    return render_run(runs, out, **options)
