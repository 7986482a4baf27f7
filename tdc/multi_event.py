"""``multi_event``: every OR-combined rising edge into an in-pixel histogram.

After S. W. Hutchings et al., "A reconfigurable 3-D-stacked SPAD imager with
in-pixel histogramming for flash LIDAR or high-speed time-of-flight imaging",
IEEE JSSC 54(11), 2947-2956 (2019): the SPADs of a macro-pixel are
OR-combined and every rising edge of the OR output is time-stamped into a
histogram, several per cycle. Two things limit it: pulses that overlap in the
OR tree merge into one (``multi_event_or_width_s``), and the converter cannot
take a new edge during its dead time (``multi_event_dead_time_s``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from tdc import _kernels
from tdc._prepare import Prepared, prepare
from tdc._timing import converter_edges
from tdc.histogram import Histogram
from tdc.histogram import counts_out as _out
from tdc.params import MultiEventParams, TdcParams, check_window_in_period

if TYPE_CHECKING:
    from detector.events import Events

__all__ = ["multi_event"]


def multi_event(events: Events, params: MultiEventParams | TdcParams) -> Histogram:
    r"""Multi-event in-pixel histogram of every macro-pixel (Hutchings et al. 2019).

    Parameters
    ----------
    events : detector.Events
        Avalanches, sorted by (cycle, t_s).
    params : MultiEventParams or TdcParams
        Bin width, window, OR pulse width, converter dead time [s], DNL.

    Returns
    -------
    Histogram
        Unlimited conversions per cycle (``max_per_cycle = 0``).

    Notes
    -----
    Each SPAD edge drives a pulse of width :math:`w_{OR}` into the OR; an edge
    while the OR is high merges. A rising edge of the OR in :math:`[0, T_w)` is
    converted unless it falls within the converter dead time :math:`d` of the
    previous conversion (non-paralyzable). For a Poisson input of rate
    :math:`R` the two limits alone give the classic rates [1]_

    .. math:: R_{OR} = R\, e^{-R w_{OR}}, \qquad R_{conv} = \frac{R}{1 + R d}.

    References
    ----------
    .. [1] G. F. Knoll, *Radiation Detection and Measurement*, 4th ed., Wiley, 2010, ch. 4.
    .. [2] S. W. Hutchings et al., IEEE JSSC 54(11), 2947-2956 (2019).
    """
    p = params if isinstance(params, MultiEventParams) else MultiEventParams.from_tdc(params)
    check_window_in_period(p.window_s, events.period_s)
    prep = prepare(events)
    state = new_state(p, prep)
    return finish(step(prep, p, state), p, prep.n_cycles, state)


def new_state(p: MultiEventParams, prep: Prepared) -> dict[str, Any]:
    """State at the start of a stream: OR outputs low, converters free."""
    return {
        "or_high_until": np.full(prep.n_macro, -np.inf),
        "free_at": np.full(prep.n_macro, -np.inf),
    }


def step(
    prep: Prepared, p: MultiEventParams, state: dict[str, Any], out: np.ndarray | None = None
) -> np.ndarray:
    """Counts of one chunk, added to ``out`` when given (a stream's running total,
    updated in place) or to a new array; ``state`` moves on to the start of the next chunk.
    """
    n_bins = round(p.window_s / p.bin_s)
    mask = _kernels.or_rising_edges(prep.starts, prep.t_abs, p.or_width_s, state["or_high_until"])
    counts = _kernels.multi_event_hist(
        prep.starts,
        prep.cyc,
        prep.ts,
        prep.t_abs,
        mask,
        p.dead_time_s,
        p.window_s,
        prep.n_cycles,
        converter_edges(p.bin_s, tuple(p.dnl_lsb)),
        n_bins,
        state["free_at"],
        _out(out, prep.n_macro, n_bins),
    )
    duration = prep.n_cycles * prep.period_s
    state["or_high_until"] -= duration
    state["free_at"] -= duration
    return counts


def finish(
    counts: np.ndarray, p: MultiEventParams, n_cycles: int, state: dict[str, Any]
) -> Histogram:
    """The Histogram of accumulated counts."""
    return Histogram(
        counts=counts,
        bin_s=p.bin_s,
        window_s=p.window_s,
        architecture="multi_event",
        n_cycles=n_cycles,
        accept_start_s=-0.5 * p.bin_s,
        accept_width_s=p.bin_s,
        max_per_cycle=0,
    )
