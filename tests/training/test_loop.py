"""The shared training harness: schedule, resume, NaN stop, wall-clock budget, the process group's
single-process behaviour and its device placement."""

from __future__ import annotations

import pytest
import torch

from wbvla_cli.cli.common import UI, Common
from wbvla_cli.runs import Run, latest_checkpoint
from wbvla_cli.training.distributed import DistContext, init_distributed
from wbvla_cli.training.loop import NanLoss, StepOutput, adamw, fit
from wbvla_cli.training.schedule import LoopConfig, decay_position, lr_at


class Regression:
    """y = 3x + 1 from fixed data: a task whose loss must fall."""

    def __init__(self, poison_at: int | None = None):
        torch.manual_seed(0)
        self._model = torch.nn.Linear(1, 1)
        self.x = torch.linspace(-1, 1, 32)[:, None]
        self.y = 3 * self.x + 1
        self.poison_at = poison_at
        self.losses: list[float] = []

    @property
    def model(self):
        return self._model

    def step(self, step, module):
        loss = ((module(self.x) - self.y) ** 2).mean()
        if step == self.poison_at:
            loss = loss * float("nan")
        return StepOutput(loss, len(self.x))

    def after_step(self, step, out):
        self.losses.append(float(out.loss.detach()))
        return {}

    def metrics(self, step, out):
        return {"loss": float(out.loss.detach())}

    def validate(self, step):
        with torch.no_grad():
            return {"val": float(((self._model(self.x) - self.y) ** 2).mean())}


def _fit(task, loop, run, resumed=False):
    return fit(task, adamw(task.model, loop), loop, run=run, run_path=run.path, resumed=resumed,
               dist=DistContext(), progress=UI(Common(quiet=True)).progress)  # fmt: skip


def test_schedule_warms_up_then_decays_to_its_floor():
    loop = LoopConfig(steps=100, lr=1.0, warmup_steps=10, min_lr_ratio=0.1)
    assert lr_at(0, loop) == pytest.approx(0.1) and lr_at(9, loop) == pytest.approx(1.0)
    assert lr_at(10, loop) == pytest.approx(1.0)
    assert lr_at(55, loop) == pytest.approx(0.55)
    assert lr_at(100, loop) == pytest.approx(0.1) and lr_at(500, loop) == pytest.approx(0.1)


def test_a_budget_further_along_than_the_steps_moves_the_decay_and_inverts():
    loop = LoopConfig(steps=100, lr=1.0, warmup_steps=10, min_lr_ratio=0.1)
    assert lr_at(20, loop, 1.0) == pytest.approx(0.1)  # the budget spent: the floor, whatever the steps
    assert lr_at(20, loop, 0.5) == pytest.approx(0.55)
    assert lr_at(55, loop, 0.2) == pytest.approx(0.55)  # the steps further along win
    assert lr_at(5, loop, 1.0) == pytest.approx(0.6)  # warmup is by steps alone
    for step in (10, 30, 55, 90, 100):
        u = (step - 10) / 90
        assert decay_position(lr_at(step, loop), loop) == pytest.approx(u, abs=1e-6)


def _lrs(run):
    return [m["lr"] for m in run.read_metrics() if "lr" in m]


def test_a_budget_ends_the_decay_and_a_resume_goes_on_from_it(tmp_path):
    # --steps far beyond what the budget reaches: the cosine must still reach its floor when the budget ends
    loop = LoopConfig(steps=1_000_000, lr=0.01, warmup_steps=5, min_lr_ratio=0.1, minutes=0.01, log_every=1,
                      val_every=10**9, checkpoint_every=10**9)  # fmt: skip
    run = Run.create(tmp_path, "toy", "decay", {})
    got = _fit(Regression(), loop, run)
    lrs = _lrs(run)
    assert 50 < got.steps < 1_000_000 and len(lrs) == got.steps
    assert lrs[5] == pytest.approx(0.01, rel=0.05)  # the peak right after warmup
    assert all(b <= a + 1e-12 for a, b in zip(lrs[5:], lrs[6:], strict=False))  # then only down
    assert lrs[-1] < 0.01 * 0.15  # at the floor (0.001) when the budget ended
    # resumed under a new budget, it goes on from that rate instead of jumping back to the steps' (the peak)
    got2 = _fit(Regression(), loop, run, resumed=True)
    again = _lrs(run)[got.steps :]
    assert got2.start == got.steps and again[0] < 0.01 * 0.15


def test_fit_learns_checkpoints_and_resumes_where_it_stopped(tmp_path):
    loop = LoopConfig(steps=60, lr=0.3, warmup_steps=5, log_every=5, val_every=20, checkpoint_every=20)
    run = Run.create(tmp_path, "toy", "a", {})
    task = Regression()
    got = _fit(task, loop, run)
    assert got.steps == 60 and got.start == 0
    assert task.losses[-1] < 0.1 * task.losses[0]
    assert latest_checkpoint(run.path).step == 60
    vals = [m for m in run.read_metrics() if "val" in m]
    assert [m["step"] for m in vals] == [20, 40, 60]
    assert list((run.path / "tensorboard").glob("events.out.tfevents.*"))  # scalars for TensorBoard too
    # a longer schedule resumed from that checkpoint starts at 60, not 0
    longer = LoopConfig(**{**loop.__dict__, "steps": 80})
    again = Regression()
    got = _fit(again, longer, run, resumed=True)
    assert got.start == 60 and got.steps == 80 and len(again.losses) == 20
    assert again.losses[0] < 0.1 * task.losses[0]  # it continued from the trained weights


def test_nan_stops_every_rank_and_names_the_last_good_checkpoint(tmp_path):
    loop = LoopConfig(steps=30, lr=0.05, warmup_steps=1, checkpoint_every=10)
    run = Run.create(tmp_path, "toy", "nan", {})
    with pytest.raises(NanLoss, match="at step 14.*last good checkpoint is step 10"):
        _fit(Regression(poison_at=14), loop, run)
    assert latest_checkpoint(run.path).step == 10


def test_budget_stops_at_once_and_keeps_the_step(tmp_path):
    loop = LoopConfig(steps=10_000, lr=0.01, warmup_steps=1, minutes=1e-6, checkpoint_every=10_000)
    run = Run.create(tmp_path, "toy", "budget", {})
    got = _fit(Regression(), loop, run)
    assert got.steps < 10_000 and latest_checkpoint(run.path).step == got.steps


def test_process_group_places_collectives_on_this_process_gpu():
    single = DistContext()
    x = torch.ones(3)
    assert single.all_reduce_sum(x) is x and single.any(True) and single.value_from_main(2.5) == 2.5
    assert single.comm_device == torch.device("cpu")
    # under NCCL the collectives must live on this rank's own GPU, not cuda:0
    assert DistContext(rank=1, world=2, local_rank=1, device="cuda:1").comm_device == torch.device("cuda:1")
    assert DistContext(rank=1, world=2, local_rank=1, device="cpu").comm_device == torch.device("cpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_cuda_without_a_gpu_is_a_one_line_error():
    from wbvla_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="no CUDA device"):
        init_distributed("cuda")
