"""The frozen ImageNet encoder (EfficientNet-Lite0 from its weights wheel): the weights load into our
architecture and classify pictures drawn here as ImageNet would, and nothing in it trains."""

import cv2
import numpy as np
import pytest
import torch

from con_bench.models.efficientnet_lite import load_pretrained, weights_sha256

SIDE = 224
# ImageNet class indices
ORANGE, TENNIS_BALL, TRAFFIC_LIGHT = 950, 852, 920


def _shaded_disc(colour, radius=90) -> np.ndarray:
    """A ball lit from the top left on a white ground, with a little surface noise."""
    yy, xx = np.mgrid[:SIDE, :SIDE].astype(np.float64)
    nx, ny = (xx - SIDE / 2) / radius, (yy - SIDE / 2) / radius
    inside = nx**2 + ny**2 < 1
    nz = np.sqrt(np.clip(1 - nx**2 - ny**2, 0, 1))
    shade = np.clip(0.25 + 0.75 * (-0.5 * nx - 0.5 * ny + 0.7 * nz), 0, 1.2)
    noise = 1 + 0.06 * np.random.default_rng(0).standard_normal((SIDE, SIDE, 1))
    ball = np.asarray(colour, float) * shade[..., None] * noise
    image = np.full((SIDE, SIDE, 3), 255, np.uint8)
    image[inside] = np.clip(ball[inside], 0, 255).astype(np.uint8)
    return image


def _tennis_ball() -> np.ndarray:
    image = _shaded_disc((200, 230, 40))
    cv2.ellipse(image, (40, 112), (60, 100), 0, -60, 60, (250, 250, 250), 6)
    cv2.ellipse(image, (184, 112), (60, 100), 0, 120, 240, (250, 250, 250), 6)
    return image


def _traffic_light() -> np.ndarray:
    image = np.full((SIDE, SIDE, 3), (120, 170, 230), np.uint8)  # sky
    cv2.rectangle(image, (80, 20), (144, 204), (30, 30, 30), -1)
    for i, colour in enumerate([(230, 30, 30), (240, 200, 30), (40, 200, 60)]):
        cv2.circle(image, (112, 50 + i * 62), 24, colour, -1)
    return image


@pytest.fixture(scope="module")
def encoder():
    return load_pretrained()


def test_the_weights_are_the_wheels_and_classify_drawn_pictures(encoder):
    assert weights_sha256().startswith("57934424")
    assert sum(p.numel() for p in encoder.parameters()) == 4_652_008  # the file's 4.69M less BN's statistics
    pictures = np.stack([_shaded_disc((255, 140, 0)), _tennis_ball(), _traffic_light()])
    with torch.no_grad():
        logits = encoder(torch.from_numpy(pictures).permute(0, 3, 1, 2).float() / 255)
    assert logits.argmax(-1).tolist() == [ORANGE, TENNIS_BALL, TRAFFIC_LIGHT]
    assert logits.softmax(-1)[1, TENNIS_BALL] > 0.5


def test_the_encoder_is_frozen_and_a_frames_features_do_not_depend_on_its_batch(encoder):
    from con_bench.models.backbone import FrozenBackbone

    assert not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    with torch.no_grad():
        assert encoder.feature_map(torch.rand(1, 3, 73, 128)).shape == (1, 1280, 3, 4)  # ceil(73/32), ceil(128/32)
    backbone = FrozenBackbone("efficientnet-lite0", (73, 128))
    frames = torch.randint(0, 256, (3, 73, 128, 3), dtype=torch.uint8)
    together, alone = backbone(frames), backbone(frames[1:2])
    assert together.shape == (3, 320 * 3 * 4) and together.dtype == torch.float16
    assert torch.equal(together[1:2], alone)  # always chunks of 16 frames: the same numbers
