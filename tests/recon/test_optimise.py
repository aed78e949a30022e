"""recon.optimise: NaN steps are survived or refused, and a run resumes from its
checkpoint bit for bit."""

import pytest
import torch

from prior import GroomfitError
from recon.optimise import RunState, optimise


def test_optimise_survives_a_nan_step_and_gives_up_on_persistent_nans(tmp_path):
    calls = {"n": 0}

    def sometimes_nan(p, step):
        calls["n"] += 1
        loss = (p - 3.0).square().sum()
        return (loss * float("nan") if calls["n"] == 2 else loss), {}

    def run():
        return RunState(tmp_path, {"config": {"run": {"checkpoint_every": 5}}, "history": {}})

    p = optimise("x", torch.zeros(2), sometimes_nan, 60, 0.2, run())
    assert torch.isfinite(p).all() and float((p - 3).abs().max()) < 0.5
    with pytest.raises(GroomfitError, match="NaN"):
        optimise("y", torch.zeros(2), lambda p, step: (p.sum() * float("nan"), {}), 20, 0.1, run())


def test_optimise_resumes_from_its_checkpoint_bit_identically(tmp_path):
    def loss(p, step):
        return (p - torch.arange(3.0)).square().sum() + 0.1 * p.abs().sum(), {}

    def run(folder, on_step=None):
        state = {"config": {"run": {"checkpoint_every": 4}}, "history": {}}
        return RunState(folder, state, on_step=on_step)

    whole = optimise("p", torch.zeros(3), loss, 12, 0.3, run(tmp_path / "a"), decay=True)

    def stop(stage, step):
        if step == 6:
            raise KeyboardInterrupt

    cut = run(tmp_path / "b", stop)
    with pytest.raises(KeyboardInterrupt):
        optimise("p", torch.zeros(3), loss, 12, 0.3, cut, decay=True)
    assert cut.state["step"] == 4  # the last checkpoint before the kill
    resumed = run(tmp_path / "b")
    resumed.state["history"] = cut.state["history"]
    again = optimise("p", torch.zeros(3), loss, 12, 0.3, resumed, decay=True)
    assert torch.equal(whole, again)
    assert len(resumed.state["history"]["p"]) == 12
