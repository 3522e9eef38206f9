"""Frames as the image encoders see them: float32 in [0, 1], downscaled by exact area averaging.

One function (``prepare_images``) for acting, training and feature caching, so all three give an
encoder the same numbers.
"""

from __future__ import annotations

import numpy as np
import torch

from con_bench.errors import InvalidInput


def prepare_images(images: torch.Tensor, input_size: tuple[int, int] | None) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float32 (..., h, w, 3) in [0, 1]: what the CNN sees. One function for
    acting and training, so both give the CNN the same numbers; per frame, so a frame comes out the same
    in any batch.

    Downscaling to ``input_size`` averages the bins of adaptive average pooling (``F.interpolate``'s
    "area" mode: rows floor(i*H/h) to ceil((i+1)*H/h), likewise columns), summed exactly in integers
    and divided once, which makes it exact and ~2x faster on CPU than pooling floats (it differs from
    ``F.interpolate`` by float rounding, <= 3e-7)."""
    if input_size is None or tuple(images.shape[-3:-1]) == tuple(input_size):
        return images.to(torch.float32) / 255.0
    lead = images.shape[:-3]
    frames = images.reshape(-1, *images.shape[-3:])
    small = torch.from_numpy(area_downscale(frames.cpu().numpy(), tuple(input_size)))
    return small.to(images.device).reshape(*lead, *small.shape[1:])


def area_downscale(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 (N, H, W, C) -> float32 (N, h, w, C): each output pixel the mean of its adaptive-pooling bin."""
    row_bins, column_bins = _bins(frames.shape[1], size[0]), _bins(frames.shape[2], size[1])
    row_widths, column_widths = row_bins[1] - row_bins[0], column_bins[1] - column_bins[0]
    if int(row_widths.max()) * int(column_widths.max()) * 255 >= 1 << 16:  # sums are uint16
        raise InvalidInput(f"area_downscale: {frames.shape[1:3]} -> {tuple(size)} is too large a downscale")
    sums = _bin_sums(_bin_sums(frames, 1, *row_bins), 2, *column_bins)
    counts = (row_widths[:, None] * column_widths[None, :] * 255).astype(np.float32)
    return sums.astype(np.float32) / counts[None, :, :, None]


def _bins(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    index = np.arange(n_out)
    return index * n_in // n_out, -(-(index + 1) * n_in // n_out)  # floor(i*n/m), ceil((i+1)*n/m)


def _bin_sums(x: np.ndarray, axis: int, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """uint16 sums of x over the bins [start, end) along ``axis``."""
    width, last = end - start, x.shape[axis] - 1
    total = np.take(x, start, axis=axis).astype(np.uint16)
    shape = [1] * x.ndim
    shape[axis] = len(start)
    for offset in range(1, int(width.max())):
        part = np.take(x, np.minimum(start + offset, last), axis=axis).astype(np.uint16, copy=False)
        inside = offset < width
        if not inside.all():
            part = part * inside.reshape(shape).astype(np.uint16)
        total += part
    return total
