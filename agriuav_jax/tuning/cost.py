"""What a value-and-gradient costs in forward rollouts, by gradient mode (measured)."""

from __future__ import annotations

__all__ = ["GRAD_COST", "gradient_cost", "resolve_grad_mode"]


#: Cost of one value-and-gradient in forward batches on the project's 2-core CPU, measured by
#: ``benchmarks/tuning.py`` on minibatches of 16 profiles of 5 s (``docs/tuning.md``; the
#: benchmark passes its own fresh measurement to the runs it compares). Reverse mode costs the
#: same for any number of tuned parameters; forward mode one forward pass plus
#: ``forward_per_param`` per parameter (fitted at 9 parameters: 8.2; at 27 it measured 15.4,
#: not 22.6, so the model over-counts forward mode for many parameters, where "auto" takes
#: reverse mode anyway).
GRAD_COST = {"reverse": 13.3, "forward_per_param": 0.8}


def _mode_costs(n_params: int) -> dict[str, float]:
    per = GRAD_COST["forward_per_param"]
    return {"reverse": GRAD_COST["reverse"], "forward": 1.0 + per * n_params}


def gradient_cost(mode: str, n_params: int) -> float:
    """Rollout-equivalents of one value-and-gradient in ``mode`` with ``n_params`` tuned
    parameters (:data:`GRAD_COST`); the budgets of the derivative-free baselines use it."""
    return _mode_costs(n_params)[resolve_grad_mode(mode, n_params)]


def resolve_grad_mode(mode: str, n_params: int) -> str:
    """``"reverse"`` or ``"forward"``; ``"auto"`` is the cheaper of the two by
    :data:`GRAD_COST` (forward for the 9 PID gains, reverse for the 27 entries of K_pid)."""
    if mode not in ("reverse", "forward", "auto"):
        raise ValueError(f"grad_mode must be 'reverse', 'forward' or 'auto', got {mode!r}")
    if mode == "auto":
        costs = _mode_costs(n_params)
        return "forward" if costs["forward"] < costs["reverse"] else "reverse"
    return mode
