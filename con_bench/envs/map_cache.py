"""The static layer of the top-down maps (everything but the agent), drawn once per scene and goal.

A stream video or the play window asks for the map after every step, but between two goals only the
agent moves: ``render_top_down`` copies the cached layer and draws the agent on the copy, so each map
still comes out exactly as a full redraw would. Layouts are frozen (their arrays read-only), so a
layout object and a goal name one layer for good.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np

LAYERS_KEPT = 16  # layers per map kind: a vector env's filmed streams and their recent goals


class StaticLayers:
    """``draw(layout, *args)`` memoised on the layout object's identity and ``args``; the least
    recently used layers go first. The layers are read-only: copy one before drawing on it."""

    def __init__(self, draw: Callable[..., np.ndarray], size: int = LAYERS_KEPT):
        self.draw = draw
        self.size = size
        self._layers: OrderedDict[tuple, tuple[object, np.ndarray]] = OrderedDict()

    def __call__(self, layout, *args) -> np.ndarray:
        key = (id(layout), *args)
        entry = self._layers.get(key)
        if entry is None or entry[0] is not layout:  # the entry holds its layout, so ids are not reused
            image = self.draw(layout, *args)
            image.flags.writeable = False
            entry = self._layers[key] = (layout, image)
            while len(self._layers) > self.size:
                self._layers.popitem(last=False)
        self._layers.move_to_end(key)
        return entry[1]
