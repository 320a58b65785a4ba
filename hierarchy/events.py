"""Which changes of the observation vector are one reward event (past the paper): a detector learned
from the dense demos, where every pickup of an item is paid.

The sparse rewards the hierarchy plays with pay an item once, so they cannot say when the iron
threshold's third iron ore comes in. The dense demos pay every pickup (+64 an iron ore), and a
pickup moves the obfuscated vector the same way whatever else the inventory holds, so a linear
classifier of the vector's change, fitted to the demos' vector-changing steps, tells a pickup from
every other change (a cobblestone, a crafted item, the pickaxe's wear)."""

from __future__ import annotations

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler

import seihai

# Logistic regression on the standardised change: the change's scale is tiny beside the vector's,
# and a pickup is one step in a hundred of the changing ones (balanced class weights).
DETECTOR_C = 10.0


class EventDetector:
    """``detector(previous, current)`` -> (B,) bool: whether each step from ``previous`` to
    ``current`` observation vectors (each (B, 64)) is the event, the dense reward ``reward_bit``. A
    detector learned from demos without the event (``model`` None) never fires."""

    def __init__(self, model: Pipeline | None, reward_bit: int):
        self.model, self.reward_bit = model, reward_bit

    def __call__(self, previous: np.ndarray, current: np.ndarray) -> np.ndarray:
        fired = seihai.inventory_changed(previous, current)
        if self.model is None or not fired.any():
            return np.zeros(len(current), dtype=bool)
        change = np.asarray(current, np.float64)[fired] - np.asarray(previous, np.float64)[fired]
        # The fitted pipeline's own arithmetic (StandardScaler.transform, then the logistic
        # regression's decision function, the event where it is above 0), without scikit-learn's
        # checks of every call's input: they cost more than the sum on a handful of rows each step.
        scaler, logistic = self.model[0], self.model[-1]
        scores = ((change - scaler.mean_) / scaler.scale_) @ logistic.coef_.T + logistic.intercept_
        fired[fired] = scores[:, 0] > 0
        return fired


def learn_event_detector(data: seihai.PhasedTransitions, reward_bit: int) -> EventDetector:
    """The detector of the steps whose dense reward holds ``reward_bit`` (MineRL's item values are
    powers of two: 64 is an iron ore), fitted to the demos' vector-changing transitions."""
    changed = data.changed
    label = (data.dense_reward[changed] & reward_bit) > 0
    if not label.any() or label.all():
        return EventDetector(None, reward_bit)
    change = data.next_obs_vector[changed].astype(np.float64) - data.obs_vector[changed]
    model = make_pipeline(
        StandardScaler(),
        LogisticRegression(C=DETECTOR_C, class_weight="balanced", max_iter=3000),
    )
    return EventDetector(model.fit(change, label), reward_bit)
