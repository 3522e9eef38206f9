import pytest
import torch

from con_bench.models import spoc, statelinformer
from con_bench.models.encoders import EncoderConfig, encoder_for


def _batch(batch=2, t_len=30, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (batch, t_len, 64, 64, 3), generator=g, dtype=torch.uint8)
    goals = torch.randint(0, 15, (batch, t_len), generator=g)
    previous = torch.randint(0, 4, (batch, t_len), generator=g)
    return images, goals, previous


def test_statelinformer_presets():
    small = statelinformer.StateLinFormer(statelinformer.preset("small"))
    n = sum(p.numel() for p in small.parameters())
    assert 1_000_000 <= n <= 5_000_000
    medium = statelinformer.preset("medium")
    # the small preset's CNN, so a trunk pretrained for the small models fits it unchanged
    assert medium.encoder.channels == small.config.encoder.channels
    n_medium = sum(p.numel() for p in statelinformer.StateLinFormer(medium).parameters())
    assert 2 * n <= n_medium <= 6_000_000  # float32: under the 25 MB a shipped checkpoint may take
    paper = statelinformer.preset("paper")
    assert (paper.n_layer, paper.d_model, paper.rwkv.n_head) == (18, 512, 32)
    with pytest.raises(ValueError, match="unknown StateLinFormer preset"):
        statelinformer.preset("huge")


def test_statelinformer_acting_step_by_step_equals_the_training_forward():
    torch.manual_seed(0)
    model = (
        statelinformer.StateLinFormer(statelinformer.preset("small", d_model=64, n_layer=2, head_size=16))
        .double()
        .eval()
    )
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    images, goals, previous = _batch()
    state = model.initial_state(2)
    state.wkv, state.time_shift, state.channel_shift = (
        state.wkv.double(),
        state.time_shift.double(),
        state.channel_shift.double(),
    )
    logits, _ = model(images, goals, previous, state, mode="chunked")
    assert logits.shape == (2, 30, 3)
    context, stepped = state, []
    for t in range(30):
        step_logits, context = model.act_step(context, images[:, t], goals[:, t], previous[:, t], torch.zeros(2))
        stepped.append(step_logits)
    torch.testing.assert_close(torch.stack(stepped, 1), logits.detach())


def test_spoc_window_and_per_task_context():
    torch.manual_seed(0)
    config = spoc.preset("small", d_model=64, n_layer=2, n_head=4, window=8)
    model = spoc.SpocPolicy(config).double().eval()
    images, goals, previous = _batch(batch=2, t_len=20)
    with pytest.raises(ValueError, match="exceeds the context of 8"):
        model(images, goals, previous, torch.zeros(2, 20, dtype=torch.long))
    # Stepping through a task: at each step the logits equal a forward pass over the last <= 8 steps.
    task_steps = torch.arange(20).repeat(2, 1)
    context = model.initial_context(2)
    for t in range(20):
        logits, context = model.act_step(context, images[:, t], goals[:, t], previous[:, t], task_steps[:, t])
        start = max(0, t + 1 - 8)
        window = model(
            images[:, start : t + 1], goals[:, start : t + 1], previous[:, start : t + 1], task_steps[:, start : t + 1]
        )
        torch.testing.assert_close(logits, window[:, -1])
    # A new task (task_step 0) in row 1 empties that row's window only.
    logits, context = model.act_step(context, images[:, 0], goals[:, 0], previous[:, 0], torch.tensor([20, 0]))
    assert context.length.tolist() == [8, 1]
    alone = model(images[1:, :1], goals[1:, :1], previous[1:, :1], torch.zeros(1, 1, dtype=torch.long))
    torch.testing.assert_close(logits[1], alone[0, -1])


def test_spoc_paper_preset_is_spocs_decoder():
    config = spoc.preset("paper")
    assert (config.n_layer, config.d_model, config.n_head, config.window) == (3, 512, 8, 100)


def test_encoder_downscales_large_frames():
    assert encoder_for((64, 64, 3), 15, 3).input_size is None
    big = encoder_for((224, 394, 3), 20, 6)
    assert big.input_size == (73, 128) and big.num_actions == 6
    encoder = statelinformer.StateLinFormer(statelinformer.preset("small", encoder=big)).encoder
    images = torch.zeros(1, 2, 224, 394, 3, dtype=torch.uint8)
    out = encoder(images, torch.zeros(1, 2, dtype=torch.long), torch.zeros(1, 2, dtype=torch.long))
    assert out.shape == (1, 2, 192)
    assert isinstance(EncoderConfig().channels, tuple)
