"""RWKV-7: the chunked form equals the step-by-step recurrence, and carried state equals one run."""

import pytest
import torch

from con_bench.models.rwkv7 import RWKV7, RWKV7Config, RWKV7State, _fla_chunk_rwkv7, wkv_chunked, wkv_recurrent


def _inputs(batch=2, t_len=37, heads=3, n=8, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    rnd = lambda *s: torch.randn(*s, generator=g, dtype=dtype)  # noqa: E731
    kk = torch.nn.functional.normalize(rnd(batch, t_len, heads, n), dim=-1)
    a = torch.rand(batch, t_len, heads, n, generator=g, dtype=dtype)
    log_decay = -0.6065 * torch.rand(batch, t_len, heads, n, generator=g, dtype=dtype)
    return (
        rnd(batch, t_len, heads, n),
        log_decay,
        rnd(batch, t_len, heads, n),
        rnd(batch, t_len, heads, n),
        -kk,
        kk * a,
        rnd(batch, heads, n, n),
    )


@pytest.mark.parametrize("t_len, chunk", [(37, 16), (16, 16), (5, 16), (64, 8)])
def test_chunked_equals_recurrent(t_len, chunk):
    r, w, k, v, a, b, h0 = _inputs(t_len=t_len)
    y1, s1 = wkv_recurrent(r, w, k, v, a, b, h0)
    y2, s2 = wkv_chunked(r, w, k, v, a, b, h0, chunk)
    torch.testing.assert_close(y1, y2, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(s1, s2, rtol=1e-10, atol=1e-10)


def test_chunked_equals_recurrent_in_float32():
    r, w, k, v, a, b, h0 = (x.float() for x in _inputs(t_len=64))
    y1, s1 = wkv_recurrent(r, w, k, v, a, b, h0)
    y2, s2 = wkv_chunked(r, w, k, v, a, b, h0, 16)
    torch.testing.assert_close(y1, y2, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(s1, s2, rtol=1e-4, atol=1e-4)


def test_recurrence_matches_the_reference_equations():
    """S_t = S_{t-1} diag(d) + (S_{t-1} a) b^T + v k^T with S = H^T (value x key), y = S r."""
    r, w, k, v, a, b, h0 = _inputs(batch=1, t_len=3, heads=1, n=4)
    s = h0[0, 0].T.clone()
    for t in range(3):
        s = (
            s @ torch.diag(torch.exp(w[0, t, 0]))
            + torch.outer(s @ a[0, t, 0], b[0, t, 0])
            + torch.outer(v[0, t, 0], k[0, t, 0])
        )
    y, h = wkv_recurrent(r, w, k, v, a, b, h0)
    torch.testing.assert_close(h[0, 0].T, s)
    torch.testing.assert_close(y[0, -1, 0], s @ r[0, -1, 0])


def _model(seed=0):
    torch.manual_seed(seed)
    model = RWKV7(RWKV7Config(d_model=64, n_layer=3, head_size=16)).double()
    with torch.no_grad():  # away from the zero initialisations, so every path matters
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return model


def _zeros(model, batch):
    state = RWKV7State.zeros(model.config, batch, dtype=torch.float64)
    state.wkv = state.wkv.double()
    return state


def test_model_chunked_equals_recurrent():
    model = _model()
    x = torch.randn(2, 41, 64, dtype=torch.float64)
    ya, sa = model(x, _zeros(model, 2), mode="chunked")
    yb, sb = model(x, _zeros(model, 2), mode="recurrent")
    torch.testing.assert_close(ya, yb)
    for name in ("time_shift", "wkv", "channel_shift"):
        torch.testing.assert_close(getattr(sa, name), getattr(sb, name))


def test_two_segments_with_carried_state_equal_one_long_run():
    model = _model(1)
    x = torch.randn(2, 70, 64, dtype=torch.float64)
    full, full_state = model(x, _zeros(model, 2), mode="chunked")
    first, state = model(x[:, :23], _zeros(model, 2), mode="chunked")
    second, state = model(x[:, 23:], state, mode="chunked")
    torch.testing.assert_close(torch.cat([first, second], 1), full)
    torch.testing.assert_close(state.wkv, full_state.wkv)
    # One step at a time with the carried state gives the same too.
    state, steps = _zeros(model, 2), []
    for t in range(70):
        y, state = model(x[:, t : t + 1], state, mode="recurrent")
        steps.append(y)
    torch.testing.assert_close(torch.cat(steps, 1), full)
    # And without the carried state the second segment differs: the memory matters.
    fresh, _ = model(x[:, 23:], _zeros(model, 2), mode="chunked")
    assert not torch.allclose(fresh, second)


def test_reset_rows_zeroes_only_those_rows():
    config = RWKV7Config(d_model=32, n_layer=2, head_size=16)
    state = RWKV7State(torch.randn(2, 3, 32), torch.randn(2, 3, 2, 16, 16), torch.randn(2, 3, 32))
    out = state.reset_rows(torch.tensor([False, True, False]))
    assert out.wkv[:, 1].abs().sum() == 0 and out.time_shift[:, 1].abs().sum() == 0
    torch.testing.assert_close(out.wkv[:, [0, 2]], state.wkv[:, [0, 2]])
    assert RWKV7State.zeros(config, 3).norm().shape == (3,)


def test_gradients_flow_through_the_chunked_form():
    model = RWKV7(RWKV7Config(d_model=32, n_layer=2, head_size=16))
    x = torch.randn(2, 20, 32, requires_grad=True)
    y, _ = model(x, mode="chunked")
    y.square().mean().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


@pytest.mark.skipif(
    _fla_chunk_rwkv7 is None or not torch.cuda.is_available(), reason="needs CUDA and flash-linear-attention"
)
def test_fla_kernel_matches_the_chunked_form():
    r, w, k, v, a, b, h0 = (x.float().cuda() for x in _inputs(t_len=64, n=16))
    y1, s1 = wkv_chunked(r, w, k, v, a, b, h0, 16)
    y2, s2 = _fla_chunk_rwkv7(r=r, w=w, k=k, v=v, a=a, b=b, scale=1.0, initial_state=h0, output_final_state=True)
    torch.testing.assert_close(y1, y2, rtol=2e-3, atol=2e-3)
    torch.testing.assert_close(s1, s2, rtol=2e-3, atol=2e-3)
