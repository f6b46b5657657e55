"""``quadarm render``: MuJoCo's offscreen renderer draws a run folder's flight (EGL here)."""

import numpy as np
import pandas as pd
import pytest

from mjx_quadarm import cli
from mjx_quadarm.loop.columns import Q_NAMES


def _run_folder(path, controller, mode, swing):
    """A flight of 2 s at 100 Hz as ``quadarm run`` writes it: the UAV moving along x, the payload swinging."""
    t = np.arange(0.0, 2.0, 0.01)
    q = np.zeros((len(t), 10))
    q[:, 0], q[:, 2] = 0.5 * t, 2.0
    q[:, 8] = swing * np.sin(2 * np.pi * t)
    ts = pd.DataFrame({"t": t, **{k: q[:, i] for i, k in enumerate(Q_NAMES)},
                       "x_ref": 0.5 * t, "y_ref": 0 * t, "z_ref": 2.0 + 0 * t,
                       "x_payload": q[:, 0] + 1.15 * np.sin(q[:, 8]), "y_payload": 0 * t,
                       "z_payload": 2.0 - 0.3 - 1.15 * np.cos(q[:, 8])})
    path.mkdir()
    ts.to_parquet(path / "timeseries.parquet")
    pd.DataFrame([{"plant": "rigid", "m_p": 0.24, "l_p": 1.15, "controller": controller, "mode": mode,
                   "k_coup": 1.0}]).to_parquet(path / "metrics.parquet")
    return path


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # JAX's warning at imageio's fork-exec of ffmpeg
def test_a_flight_renders_side_by_side_frames_that_are_not_blank_and_move(tmp_path, capsys):
    from PIL import Image

    a = _run_folder(tmp_path / "pd", "pd", "none", 0.0)
    b = _run_folder(tmp_path / "coop", "mcg", "coop", 0.5)
    assert cli.main(["render", str(a), str(b), "--out", str(tmp_path / "r"), "--fps", "5", "--seconds", "1",
                     "--size", "160x120"]) == 0
    gif = Image.open(tmp_path / "r" / "flight.gif")
    frames = []
    for i in range(gif.n_frames):
        gif.seek(i)
        frames.append(np.asarray(gif.convert("RGB"), dtype=float))
    assert len(frames) == 5 and frames[0].shape == (120, 320, 3)
    for f in frames:
        assert f.std() > 10  # drawn, not one colour
        assert np.abs(f[:, :160] - f[:, 160:]).mean() > 0.5  # the two panels differ (the swinging payload)
    moved = (np.abs(frames[0] - frames[-1]).max(axis=2) > 30).sum()
    assert moved > 100, moved  # pixels that changed between the first and last frame (payload, trace, clock)
    assert (tmp_path / "r" / "flight.png").exists()
    # the MP4 (the test extra installs its writer): the same frames, H.264 at the same rate
    import imageio.v3 as iio

    video = iio.imread(tmp_path / "r" / "flight.mp4", plugin="FFMPEG").astype(float)
    assert video.shape == (5, 120, 320, 3) and iio.immeta(tmp_path / "r" / "flight.mp4", plugin="FFMPEG")["fps"] == 5
    assert all(np.abs(v - f).mean() < 6 for v, f in zip(video, frames))  # lossy, but the GIF's pictures (~2)
    changed = lambda a, b: int((np.abs(a - b).max(axis=2) > 30).sum())  # noqa: E731
    assert changed(video[-1], frames[-1]) < changed(video[-1], frames[0])  # in the GIF's order
    assert cli.main(["render", str(tmp_path / "none"), "--out", str(tmp_path / "r2")]) == 2
    assert "dir:" in capsys.readouterr().err
    assert cli.main(["render", str(a), "--out", str(tmp_path / "r3"), "--size", "big"]) == 2


def test_a_plant_without_an_mjcf_to_draw_is_one_line(tmp_path, capsys):
    a = _run_folder(tmp_path / "a", "pd", "none", 0.0)
    pd.DataFrame([{"plant": "dragged", "m_p": 0.24, "l_p": 1.15, "controller": "pd", "mode": "none",
                   "k_coup": 0.0}]).to_parquet(a / "metrics.parquet")
    assert cli.main(["render", str(a), "--out", str(tmp_path / "r")]) == 2
    assert "rendering a 'dragged' plant is not supported" in capsys.readouterr().err


def test_a_row_that_is_not_there_is_one_line(tmp_path, capsys):
    """``--row``: one sweep folder, a computed row; each mistake one line naming the field (exit 2)."""
    sweep = tmp_path / "sweep"
    (sweep / "rows").mkdir(parents=True)
    (sweep / "spec.toml").write_text("[sweep]\nname = \"s\"\n")
    pd.DataFrame({"row": [0, 1]}).to_parquet(sweep / "rows" / "chunk-00000.parquet")
    assert cli.main(["render", str(sweep), "--row", "7", "--out", str(tmp_path / "r")]) == 2
    assert "row: 7 is not a computed row" in capsys.readouterr().err
    assert cli.main(["render", str(sweep), str(sweep), "--row", "0", "--out", str(tmp_path / "r")]) == 2
    assert "row: --row takes one sweep folder" in capsys.readouterr().err
    assert cli.main(["render", str(tmp_path), "--row", "0", "--out", str(tmp_path / "r")]) == 2
    assert "is not a sweep folder" in capsys.readouterr().err
