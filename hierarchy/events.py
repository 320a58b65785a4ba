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
        if model is not None:
            scaler, logistic = model[0], model[-1]
            if not (
                len(model) == 2
                and isinstance(scaler, StandardScaler)
                and scaler.with_mean
                and scaler.with_std
                and isinstance(logistic, LogisticRegression)
                and list(logistic.classes_) == [False, True]
            ):
                raise ValueError(f"not a fitted scaler and binary logistic regression: {model}")
            self.mean, self.scale = scaler.mean_, scaler.scale_
            self.coef, self.intercept = logistic.coef_, logistic.intercept_

    def scores(self, change: np.ndarray) -> np.ndarray:
        """(N,) the model's decision function on (N, 64) float64 vector changes, the event where it
        is above 0: the fitted pipeline's own arithmetic (StandardScaler.transform, then
        LogisticRegression.decision_function) without scikit-learn's checks of every call's input,
        which cost more than the sum on the handful of rows a step gives it."""
        return (((change - self.mean) / self.scale) @ self.coef.T + self.intercept)[:, 0]

    def __call__(self, previous: np.ndarray, current: np.ndarray) -> np.ndarray:
        fired = seihai.inventory_changed(previous, current)
        if self.model is None or not fired.any():
            return np.zeros(len(current), dtype=bool)
        change = np.asarray(current, np.float64)[fired] - np.asarray(previous, np.float64)[fired]
        fired[fired] = self.scores(change) > 0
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
