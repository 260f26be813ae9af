"""The native Adam step (radiant.train.adam) against torch.optim.Adam."""

import pytest
import torch

from radiant.render import native
from radiant.train.adam import step_and_zero_grad

pytestmark = pytest.mark.skipif(not native.is_available(), reason="native library not built")

SHAPES = {"means": (700, 3), "quats": (700, 4), "opacities": (700,), "shN": (700, 15, 3)}


def make(fused: bool) -> tuple[dict[str, torch.nn.Parameter], dict[str, torch.optim.Adam]]:
    g = torch.Generator().manual_seed(0)
    params = {k: torch.nn.Parameter(torch.randn(s, generator=g)) for k, s in SHAPES.items()}
    lrs = {"means": 1e-3, "quats": 1e-2, "opacities": 5e-2, "shN": 1.25e-4}
    opts = {k: torch.optim.Adam([{"params": [p], "lr": lrs[k], "name": k}], eps=1e-15, fused=fused)
            for k, p in params.items()}  # fmt: skip
    return params, opts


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
    before = native.get_num_threads()
    outs = []
    try:
        for n in (1, 2, 4):
            native.set_num_threads(n)
            params, opts = make(True)
            for k in SHAPES:
                params[k].grad = torch.ones(SHAPES[k]) * 0.3
            step_and_zero_grad(opts.values())
            outs.append([params[k].detach().clone() for k in SHAPES])
    finally:
        native.set_num_threads(before)
    for o in outs[1:]:
        assert all(torch.equal(a, b) for a, b in zip(o, outs[0], strict=True))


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
    before = native.get_num_threads()
    outs = []
    try:
        for n in (1, 2, 3):
            native.set_num_threads(n)
            params, opts = make(True)
            for k in SHAPES:
                params[k].grad = torch.ones(SHAPES[k]) * 0.3
            step_and_zero_grad(opts.values(), mask)
            outs.append([params[k].detach().clone() for k in SHAPES])
    finally:
        native.set_num_threads(before)
    for o in outs[1:]:
        assert all(torch.equal(a, b) for a, b in zip(o, outs[0], strict=True))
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


def _selective_reference(p: torch.Tensor, m: torch.Tensor, v: torch.Tensor, grad: torch.Tensor, rows: torch.Tensor,
                         lr: float, step: int, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-15) -> None:
    """gsplat's SelectiveAdam written out in float64: the selected rows take torch's Adam update,
    the others keep p, m and v; the bias correction counts every step."""
    sel = rows
    m[sel] = beta1 * m[sel] + (1 - beta1) * grad[sel]
    v[sel] = beta2 * v[sel] + (1 - beta2) * grad[sel] ** 2
    denom = (v[sel] / (1 - beta2**step)).sqrt() + eps
    p[sel] -= lr / (1 - beta1**step) * m[sel] / denom


def test_rows_update_only_the_selected_rows_as_selective_adam() -> None:
    """``rows=``: the rows left out keep their values and moments bit for bit, the selected ones
    follow SelectiveAdam (a different row set every step, as a camera's visible set is)."""
    ours, ours_opt = make(True)
    lrs = {k: ours_opt[k].param_groups[0]["lr"] for k in SHAPES}
    ref = {k: ours[k].detach().double().clone() for k in SHAPES}
    mom = {k: (torch.zeros_like(ref[k]), torch.zeros_like(ref[k])) for k in SHAPES}
    g = torch.Generator().manual_seed(3)
    for step in range(1, 9):
        rows = torch.rand(700, generator=g) < 0.3
        rows[200 + 10 * step: 260 + 10 * step] = True  # a run of visible rows, as in spatial order
        before = {k: (ours[k].detach().clone(), *(t.clone() for t in (
            ours_opt[k].state[ours[k]]["exp_avg"], ours_opt[k].state[ours[k]]["exp_avg_sq"]))
        ) if ours_opt[k].state else None for k in SHAPES}
        for k, shape in SHAPES.items():
            grad = torch.randn(shape, generator=g)
            ours[k].grad = grad.clone()
            _selective_reference(ref[k], *mom[k], grad.double(), rows, lrs[k], step)
        step_and_zero_grad(ours_opt.values(), rows=rows)
        for k in SHAPES:
            st = ours_opt[k].state[ours[k]]
            assert float(st["step"]) == step
            if before[k] is not None:
                p0, m0, v0 = before[k]
                assert torch.equal(ours[k].detach()[~rows], p0[~rows])
                assert torch.equal(st["exp_avg"][~rows], m0[~rows]) and torch.equal(st["exp_avg_sq"][~rows], v0[~rows])
    for k in SHAPES:
        assert ours[k].grad is None
        torch.testing.assert_close(ours[k].detach().double(), ref[k], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(ours_opt[k].state[ours[k]]["exp_avg"].double(), mom[k][0], rtol=1e-5, atol=1e-7)


def test_rows_with_trainable_update_their_intersection_and_torch_s_path_agrees() -> None:
    frozen = _frozen_mask()
    rows = torch.zeros(700, dtype=torch.bool)
    rows[50:400] = True
    both, both_opt = make(True)
    one, one_opt = make(True)
    for k in SHAPES:
        both[k].grad = torch.full(SHAPES[k], 0.5)
        one[k].grad = torch.full(SHAPES[k], 0.5)
    step_and_zero_grad(both_opt.values(), frozen, rows=rows)
    step_and_zero_grad(one_opt.values(), rows=(rows & frozen).contiguous())
    for k in SHAPES:
        assert torch.equal(both[k].detach(), one[k].detach())
    # an optimiser the native step does not cover (amsgrad) keeps the rows left out as they were
    p = torch.nn.Parameter(torch.ones(700, 3))
    opt = torch.optim.Adam([p], lr=0.1, amsgrad=True)
    p.grad = torch.full((700, 3), 2.0)
    step_and_zero_grad([opt], rows=rows)
    assert torch.equal(p.detach()[~rows], torch.ones(int((~rows).sum()), 3))
    assert (p.detach()[rows] < 1).all()
    assert not opt.state[p]["exp_avg"][~rows].any() and opt.state[p]["exp_avg"][rows].all()
