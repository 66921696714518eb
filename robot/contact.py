"""Ground-contact sensing: the low-pass filter over per-step floor-touch flags.

Every physics step records which links touch the floor as a bit mask; a digital 2nd-order
low-pass (f = 10 Hz, Q = 0.8, docs/humanoid-model.md §2) runs over those flags, and a link
counts as touching while its filtered level is above ``CONTACT_THRESHOLD``. The compiled loop
runs the same filter in C (robot/cloop.c); :func:`lowpass` is the Python reference.
"""

from __future__ import annotations

import math

import numpy as np

#: Ground-contact filter (docs/humanoid-model.md §2): 2nd-order low-pass, f = 10 Hz, Q = 0.8.
CONTACT_FILTER_HZ = 10.0
CONTACT_FILTER_Q = 0.8
CONTACT_THRESHOLD = 0.1

#: Touch masks kept before the contact filter runs on them (both loops).
TOUCH_LOG_FLUSH = 100_000


def filter_coefficients(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital 2nd-order low-pass (bilinear transform of w0^2 / (s^2 + s w0/Q + w0^2))."""
    from scipy import signal

    w0 = 2 * math.pi * CONTACT_FILTER_HZ
    return signal.bilinear([w0 * w0], [1.0, w0 / CONTACT_FILTER_Q, w0 * w0], fs=1.0 / dt)


def initial_state(b: np.ndarray, a: np.ndarray, first_mask: int, n_links: int) -> np.ndarray:
    """The filter's state at an episode's first step: steady state on that step's flags."""
    from scipy import signal

    zi0 = signal.lfilter_zi(b, a)
    first = ((first_mask >> np.arange(n_links)) & 1).astype(float)
    return zi0[:, None] * first[None, :]


def lowpass(
    b: np.ndarray, a: np.ndarray, masks: np.ndarray, zi: np.ndarray, touched: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Run the filter over ``masks`` from state ``zi``: (the last level per link, the new state).

    ``touched`` (per link) is or-ed in place with "the level exceeded the threshold"."""
    from scipy import signal

    flags = ((masks[:, None] >> np.arange(len(touched))) & 1).astype(float)
    y, zi = signal.lfilter(b, a, flags, axis=0, zi=zi)
    touched |= (y > CONTACT_THRESHOLD).any(axis=0)
    return y[-1], zi
