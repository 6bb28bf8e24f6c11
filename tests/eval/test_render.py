import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported (CI sets it too)

import numpy as np
import pytest
import torch

from torchrl_defog.eval import render as R
from torchrl_defog.eval.render import (
    GhostRenderer,
    RenderUnavailableError,
    ghost_state,
    record_rollout,
    render_checkpoint,
    render_frames,
    render_unavailable_reason,
    save_strip,
    save_video,
    strip_indices,
)


def obs_policy(td):
    """Deterministic, observation-dependent: the actions depend on what the agent saw."""
    obs = td["observation"]
    td["action"] = torch.tanh(2.0 * obs[..., :6] - obs[..., 8:14])
    return td


@pytest.fixture(scope="module")
def cheetah_record():
    return record_rollout(obs_policy, "halfcheetah", drop_rate=0.7, steps=40, seed=3)


# -- recording (no GL) ----------------------------------------------------------------------------
def test_ghost_is_the_held_observation_at_dropped_steps(cheetah_record):
    rec = cheetah_record
    nq = rec.true_qpos.shape[1]
    assert len(rec) == 41 and not rec.dropped[0]
    last = rec.last_delivered()
    assert not rec.dropped[last].any(), "a last-delivered frame is itself dropped"
    dropped = np.flatnonzero(rec.dropped)
    assert dropped.size > 10
    for t in dropped:
        # the observation is the transform's held value: exactly the one of the last delivered frame
        np.testing.assert_array_equal(rec.observation[t], rec.observation[last[t]])
        qpos, qvel = rec.ghost(t)
        np.testing.assert_array_equal(qpos[1:], rec.observation[t][: nq - 1])
        np.testing.assert_array_equal(qvel, rec.observation[t][nq - 1:])
        # ... i.e. the true state when that frame was delivered (float32 observations) ...
        np.testing.assert_allclose(qpos[1:], rec.true_qpos[last[t], 1:], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(qvel, rec.true_qvel[last[t]], rtol=1e-6, atol=1e-5)
        # ... with the x position recorded from the true env at delivery time
        assert qpos[0] == rec.true_qpos[last[t], 0]
    # not recomputed from the true state: at dropped steps the ghost lags the true body
    lag = [np.abs(rec.ghost(t)[0] - rec.true_qpos[t]).max() for t in dropped]
    assert min(lag) > 1e-4
    # at delivered steps the observation is the true one
    for t in np.flatnonzero(~rec.dropped):
        true_obs = np.concatenate([rec.true_qpos[t, 1:], rec.true_qvel[t]]).astype(np.float32)
        np.testing.assert_array_equal(rec.observation[t], true_obs.astype(np.float64))
        assert rec.held_x[t] == rec.true_qpos[t, 0]
    # the span counts the steps since the last delivered frame
    assert (rec.drop_span[~rec.dropped] == 0).all()
    assert (rec.drop_span[dropped] == dropped - last[dropped]).all()


def test_record_follows_the_eval_drop_stream(cheetah_record):
    again = record_rollout(obs_policy, "halfcheetah", drop_rate=0.7, steps=40, seed=3)
    np.testing.assert_array_equal(again.dropped, cheetah_record.dropped)
    np.testing.assert_array_equal(again.true_qpos, cheetah_record.true_qpos)
    other = record_rollout(obs_policy, "halfcheetah", drop_rate=0.7, steps=40, seed=3, episode=1)
    assert not np.array_equal(other.dropped, cheetah_record.dropped)


def test_blind_run_sees_only_the_first_frame():
    rec = record_rollout(obs_policy, "halfcheetah", drop_rate=1.0, steps=15, seed=0)
    assert not rec.dropped[0] and rec.dropped[1:].all()
    assert (rec.observation == rec.observation[0]).all()
    assert (rec.held_x == rec.true_qpos[0, 0]).all()
    np.testing.assert_array_equal(rec.drop_span, np.arange(16))
    b = rec.blind_summary()
    assert b["blind_since"] == 0 and b["blind_steps"] == 15
    assert b["forward_m"] == pytest.approx(rec.true_qpos[-1, 0] - rec.true_qpos[0, 0])
    assert b["furthest_m"] == pytest.approx(rec.true_qpos[:, 0].max() - rec.true_qpos[0, 0])
    assert R.caption_lines(rec, 5)[1] == "blind  k=5"


def test_record_stops_at_episode_end():
    def fall(td):
        td["action"] = torch.ones(*td.batch_size, 3)
        return td

    rec = record_rollout(fall, "hopper", drop_rate=0.5, steps=500, seed=0)
    assert rec.done and len(rec) < 501
    assert rec.returns[-1] == pytest.approx(rec.reward.sum())


def test_ghost_state_and_indices_validate():
    with pytest.raises(ValueError, match="nq - 1 = 5"):
        ghost_state(np.zeros(3), 0.0, nq=6)
    assert strip_indices(10, 3) == [0, 4, 9]
    assert strip_indices(10, 20) == list(range(10))  # never more frames than there are
    with pytest.raises(ValueError, match="empty"):
        strip_indices(10, 3, window=(12, 20))
    with pytest.raises(ValueError, match="steps"):
        record_rollout(obs_policy, "halfcheetah", steps=0)


def test_no_gl_gives_a_clear_error(monkeypatch):
    import mujoco

    def broken(*a, **k):
        raise RuntimeError("no EGL display")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    with pytest.raises(RenderUnavailableError, match="MUJOCO_GL=osmesa"):
        GhostRenderer("hopper", width=8, height=8)
    assert "no EGL display" in render_unavailable_reason()


# -- rendering (needs a GL backend) ---------------------------------------------------------------
_NO_GL = render_unavailable_reason()
needs_gl = pytest.mark.skipif(_NO_GL is not None, reason=f"no MuJoCo rendering here: {_NO_GL}")


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.datasets import generate_dataset
    from torchrl_defog.trainers.recipe import train_run

    root = tmp_path_factory.mktemp("minari")
    generate_dataset("hopper", "medium", steps=1500, out=root)
    cfg = get_preset("tiny", dataset_root=str(root), logger="none")
    return train_run(cfg, tmp_path_factory.mktemp("run"), progress=False)["final"]


def _orange(img):
    img = img.astype(int)
    return int(((img[..., 0] > 150) & (img[..., 0] - img[..., 2] > 80) & (img[..., 1] > 60)).sum())


@needs_gl
def test_ghost_is_drawn_translucent_and_tinted():
    with GhostRenderer("halfcheetah", width=96, height=64) as r:
        q = r.model.qpos0.copy()
        alone = r.render(q)
        shifted = q.copy()
        shifted[0] -= 0.8
        both = r.render(q, ghost_qpos=shifted)
        same = r.render(q, ghost_qpos=q)
    assert alone.shape == (64, 96, 3) and alone.dtype == np.uint8
    assert not np.array_equal(alone, both)
    assert _orange(both) > _orange(alone) + 20
    # a ghost on top of the true body tints it: translucent, so the body shows through
    assert _orange(same) > _orange(alone)


@needs_gl
def test_render_checkpoint_writes_frames_of_the_expected_size(tiny_checkpoint, tmp_path):
    from PIL import Image

    res = render_checkpoint(tiny_checkpoint, tmp_path / "run.gif", steps=4, width=40, height=32,
                            captions=False, strip=3)
    n = len(res.record)
    assert n == 5 and res.frames == n
    with Image.open(res.video) as gif:
        assert gif.size == (40, 32)
        assert gif.n_frames == n
    with Image.open(res.strip) as strip:
        assert strip.size == (3 * 40 + 2 * 2, 32)
    assert res.strip.name == "run_strip.png"
    assert {"record_s", "video_s", "strip_s"} <= set(res.timing)


@needs_gl
def test_captions_keep_the_size_and_mp4_falls_back_to_gif(tiny_checkpoint, tmp_path, monkeypatch, capsys):
    rec = render_checkpoint(tiny_checkpoint, None, steps=3, strip=1, strip_out=tmp_path / "s.png",
                            width=64, height=64).record
    frames = render_frames(rec, width=64, height=64)
    assert len(frames) == 4 and all(f.shape == (64, 64, 3) for f in frames)
    plain = render_frames(rec, width=64, height=64, captions=False, indices=[2])[0]
    assert not np.array_equal(frames[2], plain)
    assert (frames[2][-4:] > 200).mean() > 0.5  # the caption band is white
    monkeypatch.setattr(R.encode, "_mp4_writer", lambda path, fps: (None, "no MP4 encoder (test)"))
    out = save_video(frames, tmp_path / "v.mp4", fps=10)
    assert out.suffix == ".gif" and out.exists()
    assert "writing a GIF instead" in capsys.readouterr().err
    with pytest.raises(ValueError, match="extension"):
        save_video(frames, tmp_path / "v.avi2")
    strip = save_strip(frames[:2], tmp_path / "t.png", gap=3, title="a title")
    from PIL import Image

    with Image.open(strip) as im:
        assert im.width == 2 * 64 + 3 and im.height > 64


@needs_gl
def test_cli_render(tiny_checkpoint, tmp_path, capsys):
    from torchrl_defog.cli import main

    rc = main(["render", str(tiny_checkpoint), "--drop-rate", "1.0", "--steps", "3", "--size", "48x40",
               "--out", str(tmp_path / "blind.gif"), "--strip", "2", "--no-captions"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "blind since frame 0" in out and "video:" in out and "strip:" in out
    assert (tmp_path / "blind.gif").exists() and (tmp_path / "blind_strip.png").exists()


def test_cli_render_errors(tiny_checkpoint, tmp_path, capsys):
    from torchrl_defog.cli import main

    rc = main(["render", str(tiny_checkpoint), "--env", "halfcheetah", "--out", str(tmp_path / "x.gif")])
    assert rc == 2
    assert "does not match the checkpoint's env 'hopper'" in capsys.readouterr().err
    assert main(["render", str(tiny_checkpoint), "--no-video"]) == 2


@needs_gl
def test_headless_fallback_when_mujoco_was_imported_first():
    # `defog render` imports torchrl (which imports mujoco, picking GLFW) before this module:
    # with MUJOCO_GL unset and no display the renderer must still find EGL / OSMesa.
    import subprocess
    import sys

    code = (
        "import torchrl.envs, mujoco\n"
        "from torchrl_defog.eval.render import GhostRenderer\n"
        "import os\n"
        "with GhostRenderer('hopper', width=16, height=16) as r:\n"
        "    img = r.render(r.model.qpos0)\n"
        "print(img.shape, os.environ['MUJOCO_GL'])\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split("\n")[-2].startswith("(16, 16, 3) ")


@needs_gl
def test_mp4_when_an_encoder_is_installed(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="no MP4 encoder installed (pip install imageio-ffmpeg)")
    import imageio.v2 as iio

    frames = [np.full((31, 41, 3), 20 * i, dtype=np.uint8) for i in range(6)]
    out = save_video(frames, tmp_path / "v.mp4", fps=10)
    assert out.suffix == ".mp4"
    reader = iio.get_reader(str(out))
    assert reader.get_meta_data()["size"] == (40, 30)  # cropped to even sizes for yuv420p
    assert sum(1 for _ in reader) == 6


def test_strip_in_rows_keeps_every_frame_in_place(tmp_path):
    """``columns``: 5 frames in rows of 2 fill 3 rows left to right; each frame lands whole at
    its cell and the unused cell stays white."""
    from PIL import Image

    frames = [np.full((6, 4, 3), 10 * (i + 1), dtype=np.uint8) for i in range(5)]
    path = save_strip(frames, tmp_path / "rows.png", gap=1, columns=2)
    with Image.open(path) as im:
        img = np.asarray(im.convert("RGB"))
    assert img.shape == (3 * 6 + 2, 2 * 4 + 1, 3)
    for i, f in enumerate(frames):
        r, c = divmod(i, 2)
        np.testing.assert_array_equal(img[r * 7:r * 7 + 6, c * 5:c * 5 + 4], f)
    assert (img[14:20, 5:9] == 255).all()  # the sixth cell: nothing drawn
    with pytest.raises(ValueError, match="columns"):
        save_strip(frames, tmp_path / "bad.png", columns=0)
