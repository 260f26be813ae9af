"""The native Adam step (radiant.train.adam) against torch.optim.Adam."""

import copy
import subprocess
import sys
from collections.abc import Callable

import pytest
import torch

from radiant.render import native_library
from radiant.train.adam import CpuAdam, step_and_zero_grad

pytestmark = pytest.mark.skipif(not native_library.is_available(), reason="native library not built")

SHAPES = {"means": (700, 3), "quats": (700, 4), "opacities": (700,), "shN": (700, 15, 3)}


LRS = {"means": 1e-3, "quats": 1e-2, "opacities": 5e-2, "shN": 1.25e-4}


def make(fused: bool) -> tuple[dict[str, torch.nn.Parameter], dict[str, torch.optim.Adam]]:
    g = torch.Generator().manual_seed(0)
    params = {k: torch.nn.Parameter(torch.randn(s, generator=g)) for k, s in SHAPES.items()}
    opts = {k: torch.optim.Adam([{"params": [p], "lr": LRS[k], "name": k}], eps=1e-15, fused=fused)
            for k, p in params.items()}  # fmt: skip
    return params, opts


def make_cpu_adam() -> tuple[dict[str, torch.nn.Parameter], dict[str, CpuAdam]]:
    g = torch.Generator().manual_seed(0)
    params = {k: torch.nn.Parameter(torch.randn(s, generator=g)) for k, s in SHAPES.items()}
    return params, {k: CpuAdam([{"params": [p], "lr": LRS[k], "name": k}], eps=1e-15) for k, p in params.items()}


def grads_at(step: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    grads = {k: torch.randn(s, generator=g) * (10.0 ** (step % 3 - 1)) for k, s in SHAPES.items()}
    grads["shN"][:300] = 0
    return grads


def on_each_thread_count(counts: tuple[int, ...], run: Callable[[], list[torch.Tensor]]) -> list[list[torch.Tensor]]:
    """``run()`` on each native thread count of ``counts`` (the count restored after); asserts every
    result is, bit for bit, the first's, and returns them."""
    before = native_library.get_num_threads()
    outs = []
    try:
        for n in counts:
            native_library.set_num_threads(n)
            outs.append(run())
    finally:
        native_library.set_num_threads(before)
    for o in outs[1:]:
        assert all(torch.equal(a, b) for a, b in zip(o, outs[0], strict=True))
    return outs


def test_cpu_adam_is_torch_adam_for_the_native_step_its_own_step_and_checkpoints() -> None:
    """CpuAdam stepped natively is torch's fused Adam stepped natively, bit for bit; its own step is
    torch's update; its state_dict is torch's, and each loads the other's."""
    ours, ours_opt = make_cpu_adam()
    ref, ref_opt = make(True)
    plain, plain_opt = make_cpu_adam()  # CpuAdam.step, torch's update in plain tensor operations
    g = torch.Generator().manual_seed(1)
    for step in range(8):
        grads = grads_at(step, g)
        for k in SHAPES:
            ours[k].grad, ref[k].grad, plain[k].grad = grads[k].clone(), grads[k].clone(), grads[k].clone()
        step_and_zero_grad(ours_opt.values())
        step_and_zero_grad(ref_opt.values())
        for opt in plain_opt.values():
            opt.step()
            opt.zero_grad()
    for k in SHAPES:
        assert torch.equal(ours[k].detach(), ref[k].detach())
        torch.testing.assert_close(plain[k].detach(), ref[k].detach(), rtol=1e-5, atol=1e-6)
        a, b = ours_opt[k].state_dict(), ref_opt[k].state_dict()
        assert a["param_groups"] == b["param_groups"]
        assert a["state"].keys() == b["state"].keys() == {0}
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert a["state"][0][key].dtype == b["state"][0][key].dtype
            assert torch.equal(a["state"][0][key], b["state"][0][key])
    # torch's state into a CpuAdam and CpuAdam's into torch's (copied, as a checkpoint does): the
    # next steps agree bit for bit
    for k in SHAPES:
        fresh = CpuAdam([{"params": [ours[k]], "lr": 1.0, "name": k}], eps=1e-15)
        fresh.load_state_dict(copy.deepcopy(ref_opt[k].state_dict()))
        assert fresh.param_groups[0]["lr"] == LRS[k]
        back = torch.optim.Adam([{"params": [ref[k]], "lr": 1.0, "name": k}], eps=1e-15, fused=True)
        back.load_state_dict(copy.deepcopy(ours_opt[k].state_dict()))
        ours_opt[k], ref_opt[k] = fresh, back
    grads = grads_at(9, g)
    for k in SHAPES:
        ours[k].grad, ref[k].grad = grads[k].clone(), grads[k].clone()
    step_and_zero_grad(ours_opt.values())
    step_and_zero_grad(ref_opt.values())
    for k in SHAPES:
        assert torch.equal(ours[k].detach(), ref[k].detach())
    with pytest.raises(ValueError, match="different number"):
        CpuAdam([{"params": [ours["means"], ours["quats"]]}]).load_state_dict(ref_opt["means"].state_dict())
    with pytest.raises(ValueError, match="weight decay"):
        CpuAdam([{"params": [ours["means"]], "weight_decay": 0.1}])


def test_training_on_the_cpu_does_not_import_torch_s_compiler() -> None:
    """The reason CpuAdam exists: a torch optimiser imports torch._dynamo (2.3 s a process)."""
    code = ("import sys; from radiant.train.warmup import warm_up; warm_up(1, steps=3); "
            "print('torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"


@pytest.mark.parametrize("fused", [True, False])
def test_native_step_matches_torch_adam(fused: bool) -> None:
    ours, ours_opt = make(fused)
    ref, ref_opt = make(fused)
    g = torch.Generator().manual_seed(1)
    for step in range(12):
        grads = {k: torch.randn(s, generator=g) * (10.0 ** (step % 3 - 1)) for k, s in SHAPES.items()}
        grads["shN"][:300] = 0  # Gaussians out of view: zero gradients, moments still decay
        for k in SHAPES:
            ours[k].grad = grads[k].clone()
            ref[k].grad = grads[k].clone()
        if step == 6:  # the trainer's schedule changes the position learning rate every step
            ours_opt["means"].param_groups[0]["lr"] = ref_opt["means"].param_groups[0]["lr"] = 3e-4
        step_and_zero_grad(ours_opt.values())
        for opt in ref_opt.values():
            opt.step()
            opt.zero_grad(set_to_none=True)
    for k in SHAPES:
        assert ours[k].grad is None
        torch.testing.assert_close(ours[k].detach(), ref[k].detach(), rtol=1e-5, atol=1e-6)
        a, b = ours_opt[k].state_dict(), ref_opt[k].state_dict()
        assert a["param_groups"] == b["param_groups"]
        sa, sb = a["state"][0], b["state"][0]
        assert sa["step"].dtype == sb["step"].dtype and float(sa["step"]) == float(sb["step"]) == 12
        torch.testing.assert_close(sa["exp_avg"], sb["exp_avg"], rtol=1e-5, atol=1e-7)
        torch.testing.assert_close(sa["exp_avg_sq"], sb["exp_avg_sq"], rtol=1e-5, atol=1e-9)


def test_uncovered_optimiser_takes_torch_step() -> None:
    p = torch.nn.Parameter(torch.ones(5))
    q = torch.nn.Parameter(torch.ones(5))
    opt = torch.optim.Adam([p], lr=0.1, weight_decay=0.5)
    ref = torch.optim.Adam([q], lr=0.1, weight_decay=0.5)
    p.grad = torch.full((5,), 2.0)
    q.grad = torch.full((5,), 2.0)
    step_and_zero_grad([opt])
    ref.step()
    assert p.grad is None and torch.equal(p.detach(), q.detach())


def test_same_result_for_any_thread_count() -> None:
    def run() -> list[torch.Tensor]:
        params, opts = make(True)
        for k in SHAPES:
            params[k].grad = torch.ones(SHAPES[k]) * 0.3
        step_and_zero_grad(opts.values())
        return [params[k].detach().clone() for k in SHAPES]

    on_each_thread_count((1, 2, 4), run)


def _frozen_mask() -> torch.Tensor:
    mask = torch.ones(700, dtype=torch.bool)
    mask[::7] = False  # scattered frozen rows
    mask[100:250] = False  # and a long run of them
    return mask


def test_masked_update_equals_zeroing_the_other_rows_gradients() -> None:
    """``trainable=`` gives bit for bit what the full native step gives after zeroing the frozen
    rows' gradients (the aggregation's refine did that before): from a fresh optimiser the frozen
    rows keep their values and zero moments."""
    mask = _frozen_mask()
    ours, ours_opt = make(True)
    ref, ref_opt = make(True)
    start = {k: ours[k].detach().clone() for k in SHAPES}
    g = torch.Generator().manual_seed(2)
    for step in range(8):
        for k, shape in SHAPES.items():
            grad = torch.randn(shape, generator=g) * (10.0 ** (step % 3 - 1))
            ours[k].grad = grad.clone()
            ref[k].grad = grad.clone()
            ref[k].grad[~mask] = 0.0
        step_and_zero_grad(ours_opt.values(), mask)
        step_and_zero_grad(ref_opt.values())
    for k in SHAPES:
        assert ours[k].grad is None
        assert torch.equal(ours[k].detach(), ref[k].detach())
        assert torch.equal(ours[k].detach()[~mask], start[k][~mask])
        assert not torch.equal(ours[k].detach()[mask], start[k][mask])
        sa, sb = ours_opt[k].state[ours[k]], ref_opt[k].state[ref[k]]
        assert not sa["exp_avg"][~mask].any() and not sa["exp_avg_sq"][~mask].any()
        assert torch.equal(sa["exp_avg"], sb["exp_avg"]) and torch.equal(sa["exp_avg_sq"], sb["exp_avg_sq"])
        assert float(sa["step"]) == float(sb["step"]) == 8


def test_masked_update_is_the_same_for_any_thread_count_and_on_torch_s_path() -> None:
    mask = _frozen_mask()

    def run() -> list[torch.Tensor]:
        params, opts = make(True)
        for k in SHAPES:
            params[k].grad = torch.ones(SHAPES[k]) * 0.3
        step_and_zero_grad(opts.values(), mask)
        return [params[k].detach().clone() for k in SHAPES]

    on_each_thread_count((1, 2, 3), run)
    # an optimiser the native step does not cover (here amsgrad) takes torch's step on gradients
    # whose other rows are zeroed
    p, q = torch.nn.Parameter(torch.ones(700, 3)), torch.nn.Parameter(torch.ones(700, 3))
    opt, ref = torch.optim.Adam([p], lr=0.1, amsgrad=True), torch.optim.Adam([q], lr=0.1, amsgrad=True)
    p.grad, q.grad = torch.full((700, 3), 2.0), torch.full((700, 3), 2.0)
    q.grad[~mask] = 0.0
    step_and_zero_grad([opt], mask)
    ref.step()
    assert p.grad is None and torch.equal(p.detach(), q.detach())
    assert torch.equal(p.detach()[~mask], torch.ones(int((~mask).sum()), 3))


def test_the_mask_is_checked() -> None:
    params, opts = make(True)
    for k in SHAPES:
        params[k].grad = torch.ones(SHAPES[k])
    with pytest.raises(ValueError, match="699 rows, a parameter has shape"):
        step_and_zero_grad(opts.values(), torch.ones(699, dtype=torch.bool))
    with pytest.raises(ValueError, match="boolean"):
        step_and_zero_grad(opts.values(), torch.ones(700))


def _rows(step: int) -> torch.Tensor:
    """A different ascending row set each step: scattered rows and a run."""
    g = torch.Generator().manual_seed(10 + step)
    keep = torch.rand(700, generator=g) < 0.3
    keep[200 + 10 * step: 320 + 10 * step] = True
    return torch.nonzero(keep).squeeze(1).to(torch.int32)


def test_row_update_is_adam_on_the_listed_rows_and_leaves_the_others_untouched() -> None:
    """``rows=`` (gsplat's SelectiveAdam): with the same rows every step it is, bit for bit, torch's
    fused Adam run on those rows alone; the other rows keep their values and zero moments."""
    rows = _rows(0)
    ours, ours_opt = make(True)
    start = {k: ours[k].detach().clone() for k in SHAPES}
    sub = {k: torch.nn.Parameter(start[k][rows.long()].clone()) for k in SHAPES}
    sub_opt = {k: torch.optim.Adam([{"params": [p], "lr": LRS[k]}], eps=1e-15, fused=True) for k, p in sub.items()}
    g = torch.Generator().manual_seed(3)
    others = torch.ones(700, dtype=torch.bool)
    others[rows.long()] = False
    for step in range(6):
        grads = grads_at(step, g)
        for k in SHAPES:
            ours[k].grad = grads[k].clone()
            sub[k].grad = grads[k][rows.long()].clone()
        step_and_zero_grad(ours_opt.values(), rows=rows)
        step_and_zero_grad(sub_opt.values())
    for k in SHAPES:
        assert ours[k].grad is None
        assert torch.equal(ours[k].detach()[rows.long()], sub[k].detach())
        assert torch.equal(ours[k].detach()[others], start[k][others])
        st = ours_opt[k].state[ours[k]]
        assert not st["exp_avg"][others].any() and not st["exp_avg_sq"][others].any()
        assert float(st["step"]) == 6


def test_row_update_with_changing_rows_matches_the_tensor_path_and_any_thread_count() -> None:
    """Rows that change every step: a row left out keeps its moments as they were (not decayed);
    the native update agrees with the update in tensor operations (a float64 optimiser, which the
    native step does not cover) and is the same on 1, 2 and 3 threads."""
    def run() -> list[torch.Tensor]:
        params, opts = make(True)
        g = torch.Generator().manual_seed(4)
        for step in range(5):
            grads = grads_at(step, g)
            for k in SHAPES:
                params[k].grad = grads[k]
            rows = _rows(step)
            out = {k: torch.zeros(0) for k in SHAPES}
            if step == 4:  # what a left-out row holds before this step
                out = {k: opts[k].state[params[k]]["exp_avg"].clone() for k in SHAPES}
            step_and_zero_grad(opts.values(), rows=rows)
        left = torch.ones(700, dtype=torch.bool)
        left[rows.long()] = False
        for k in SHAPES:
            assert torch.equal(opts[k].state[params[k]]["exp_avg"][left], out[k][left])
        return [params[k].detach().clone() for k in SHAPES]

    outs = on_each_thread_count((1, 2, 3), run)
    g0 = torch.Generator().manual_seed(0)
    wide = {k: torch.nn.Parameter(torch.randn(s, generator=g0).double()) for k, s in SHAPES.items()}
    wide_opt = {k: CpuAdam([{"params": [p], "lr": LRS[k]}], eps=1e-15) for k, p in wide.items()}
    g = torch.Generator().manual_seed(4)
    for step in range(5):
        grads = grads_at(step, g)
        for k in SHAPES:
            wide[k].grad = grads[k].double()
        step_and_zero_grad(wide_opt.values(), rows=_rows(step))
    for k, ours in zip(SHAPES, outs[0], strict=True):
        assert wide[k].grad is None
        torch.testing.assert_close(ours, wide[k].detach().float(), rtol=1e-5, atol=1e-6)


def test_the_rows_are_checked() -> None:
    params, opts = make(True)
    for k in SHAPES:
        params[k].grad = torch.ones(SHAPES[k])
    with pytest.raises(ValueError, match="int32"):
        step_and_zero_grad(opts.values(), rows=torch.arange(10))
    with pytest.raises(ValueError, match="ascending, distinct and in"):
        step_and_zero_grad(opts.values(), rows=torch.tensor([3, 2], dtype=torch.int32))
    with pytest.raises(ValueError, match="ascending, distinct and in"):
        step_and_zero_grad(opts.values(), rows=torch.tensor([5, 700], dtype=torch.int32))
    with pytest.raises(ValueError, match="not both"):
        step_and_zero_grad(opts.values(), torch.ones(700, dtype=torch.bool), rows=torch.arange(3, dtype=torch.int32))
    p = torch.nn.Parameter(torch.ones(700, 3))
    p.grad = torch.ones(700, 3)
    with pytest.raises(ValueError, match="plain Adam only"):
        step_and_zero_grad([torch.optim.Adam([p], lr=0.1, amsgrad=True)], rows=torch.arange(3, dtype=torch.int32))
