import h5py
import numpy as np
import pytest

from wbvla_cli.errors import ConfigError
from wbvla_cli.lmo.arm_motion import (
    DATASET,
    PRIMITIVES,
    ClipLibrary,
    ClipPlayer,
    RandomArmTargets,
    generate_library,
    read_clip_file,
    write_clip_file,
)
from wbvla_cli.lmo.env import default_clip_library
from wbvla_cli.robots import registry
from wbvla_cli.robots.model import compile_robot


@pytest.fixture(scope="module")
def x2_lib():
    spec = registry.get("x2")
    model = compile_robot(spec)
    rng = np.array([model.jnt_range[model.joint(j).id] for j in spec.arms])
    return default_clip_library(spec, model, seed=3), rng


def test_generated_library_is_smooth_within_limits_and_covers_the_primitives(x2_lib):
    lib, rng = x2_lib
    assert lib.width == 14
    assert {n.rsplit("_", 1)[0] for n in lib.names} == set(PRIMITIVES)
    for clip in lib.clips:
        assert (clip >= rng[:, 0] - 1e-12).all() and (clip <= rng[:, 1] + 1e-12).all()
        vel = np.abs(np.diff(clip, axis=0)) * lib.fps
        assert vel.max() < 5.0  # rad/s: smooth, no jumps (peak of a min-jerk segment at 2.5 rad/s mean)
        assert np.ptp(clip, axis=0).max() > 0.2  # it actually moves


def test_clip_file_round_trip_is_exact(tmp_path, x2_lib):
    lib, _ = x2_lib
    p = write_clip_file(tmp_path / "aligned_joints.h5", lib)
    back = read_clip_file(p)
    assert back.names == lib.names and back.fps == pytest.approx(lib.fps)
    for a, b in zip(lib.clips, back.clips, strict=True):
        np.testing.assert_array_equal(a, b)
    with h5py.File(p) as h:
        assert h[DATASET].shape == (lib.frames, 14)


def test_plain_agibot_file_is_one_clip_with_nanosecond_timestamps(tmp_path):
    pos = np.random.default_rng(0).uniform(-0.5, 0.5, (90, 14))
    with h5py.File(tmp_path / "aligned_joints.h5", "w") as h:
        h.create_dataset(DATASET, data=pos)
        h.create_dataset("timestamp", data=(np.arange(90) * 1e9 / 30).astype(np.int64))
    lib = read_clip_file(tmp_path)
    assert len(lib.clips) == 1 and lib.fps == pytest.approx(30.0)


@pytest.mark.parametrize(
    "data,fragment",
    [
        (np.zeros((50, 12)), "12 joints per row"),
        (np.full((50, 14), np.nan), "NaN"),
        (np.zeros((1, 14)), "fewer than 2 frames"),
    ],
)
def test_bad_clip_files_are_one_line_errors(tmp_path, data, fragment):
    p = tmp_path / "bad.h5"
    with h5py.File(p, "w") as h:
        h.create_dataset(DATASET, data=data)
    with pytest.raises(ConfigError, match=fragment):
        read_clip_file(p)


def test_missing_dataset_and_non_hdf5(tmp_path):
    p = tmp_path / "empty.h5"
    with h5py.File(p, "w") as h:
        h.create_dataset("other", data=np.zeros(3))
    with pytest.raises(ConfigError, match="no dataset"):
        read_clip_file(p)
    q = tmp_path / "text.h5"
    q.write_text("not hdf5")
    with pytest.raises(ConfigError, match="cannot be read as HDF5"):
        read_clip_file(q)
    with pytest.raises(ConfigError, match="not found"):
        read_clip_file(tmp_path / "missing.h5")


def test_player_time_warp_follows_the_paper():
    t = np.linspace(0, 4, 121)
    clip = np.stack([t] * 14, axis=1)  # position = clip time, so the played time is readable
    lib = ClipLibrary([clip], ["ramp"], fps=30.0)
    rng = np.random.default_rng(0)
    dt = 0.02
    pl = ClipPlayer(lib, 64, dt, rng, np.zeros(14), noise_std=0.0)
    assert (pl.length >= 0.8 - 1e-12).all() and (pl.length <= 2.5 + 1e-12).all()
    assert (pl.gamma >= 0.8).all() and (pl.gamma <= 1.5).all()
    om0, g, L = pl.omega.copy(), pl.gamma.copy(), pl.length.copy()
    pl.step()
    inc = pl.omega - om0
    alive = pl.omega > 0  # envs whose segment did not roll over
    assert (inc[alive] >= (g[alive] - 0.25) * dt - 1e-12).all() and (
        inc[alive] <= (g[alive] + 0.25) * dt + 1e-12
    ).all()
    assert (pl.omega <= L + 1e-12).all()
    q = pl.positions()
    np.testing.assert_allclose(q[:, 0], pl.t0 + pl.omega, atol=1e-9)


def test_player_noise_amplitude_and_speed():
    clip = np.tile(np.linspace(0, 1, 61)[:, None], (1, 14))
    lib = ClipLibrary([clip], ["c"], fps=30.0)
    rng = np.random.default_rng(1)
    pl = ClipPlayer(lib, 4000, 0.02, rng, np.zeros(14), noise_std=0.05)
    noisy = pl.step()
    clean = pl.positions()
    r = noisy - clean
    rolled = pl.omega == 0
    assert abs(r[~rolled].std() - 0.05) < 0.005
    amp = ClipPlayer(lib, 8, 0.02, np.random.default_rng(2), np.full(14, 0.5), noise_std=0.0, amplitude=1.5)
    base = ClipPlayer(lib, 8, 0.02, np.random.default_rng(2), np.full(14, 0.5), noise_std=0.0)
    np.testing.assert_allclose(amp.positions() - 0.5, 1.5 * (base.positions() - 0.5))
    # a range: one scale per segment, drawn in it, redrawn when the segment rolls over
    wide = ClipPlayer(
        lib, 256, 0.02, np.random.default_rng(3), np.zeros(14), noise_std=0.0, amplitude=(1.0, 1.6)
    )
    a = wide.amplitude[:, 0].copy()
    assert (a >= 1.0).all() and (a <= 1.6).all() and a.std() > 0.1
    f = (wide.t0 + wide.omega) * lib.fps
    np.testing.assert_allclose(wide.positions()[:, 0], a * np.interp(f, np.arange(61), np.linspace(0, 1, 61)))
    for _ in range(200):
        wide.step()
    assert not np.allclose(wide.amplitude[:, 0], a)


def test_random_targets_curriculum_widens_from_the_default():
    rng = np.random.default_rng(0)
    d = np.zeros(14)
    gen = RandomArmTargets(256, 0.02, rng, d, np.full(14, -1.0), np.full(14, 1.0), interval_s=0.2)
    gen.factor = 0.0
    gen.reset(np.arange(256))
    qs = np.array([gen.step() for _ in range(30)])
    np.testing.assert_allclose(qs, 0.0)
    gen.factor = 0.5
    gen.reset(np.arange(256))
    qs = np.array([gen.step() for _ in range(30)])
    assert np.abs(qs).max() <= 0.5 + 1e-12 and np.abs(qs).max() > 0.3
    assert np.abs(np.diff(qs, axis=0)).max() <= 1.0 / 10 + 1e-9  # interpolated over 10 steps


def test_generator_refuses_other_arm_sizes():
    with pytest.raises(ConfigError, match="14 arm joints"):
        generate_library(np.zeros(12), -np.ones(12), np.ones(12))


@pytest.mark.parametrize("amp", [(1.6, 1.0), (0.0, 1.0), (1.0, 3.5)])
def test_bad_arm_amplitude_ranges_are_refused(amp):
    from wbvla_cli.lmo.config import TrainLmoConfig

    with pytest.raises(ConfigError, match="arms.amplitude"):
        TrainLmoConfig(num_envs=2, threads=1, stage2={"arms": {"amplitude": list(amp)}}).env_config(
            2
        ).validate()
