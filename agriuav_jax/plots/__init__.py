"""Figures (matplotlib), imported only by the layers that draw: nothing on the jitted path.

- :mod:`~agriuav_jax.plots.figures`: rollouts (the paper's Figs 5–15), Monte-Carlo histograms
  and fan charts, tuning curves, certificates, falsification, dose maps.
"""

from .figures import attitude as attitude
from .figures import before_after as before_after
from .figures import certificate_figures as certificate_figures
from .figures import dose_comparison_figure as dose_comparison_figure
from .figures import dose_figure as dose_figure
from .figures import falsification_figure as falsification_figure
from .figures import fan_chart as fan_chart
from .figures import fan_chart_percentiles as fan_chart_percentiles
from .figures import histograms as histograms
from .figures import loss_curves as loss_curves
from .figures import mass_profile as mass_profile
from .figures import plan_front_figure as plan_front_figure
from .figures import position_tracking as position_tracking
from .figures import save_figure as save_figure
from .figures import scenario_figures as scenario_figures
from .figures import spray_campaign_figure as spray_campaign_figure
from .figures import trajectory_3d as trajectory_3d
from .figures import tuning_comparison as tuning_comparison
from .figures import worst_cases as worst_cases
from .figures import z_error_comparison as z_error_comparison

__all__ = [
    "trajectory_3d",
    "position_tracking",
    "attitude",
    "mass_profile",
    "plan_front_figure",
    "scenario_figures",
    "z_error_comparison",
    "save_figure",
    "histograms",
    "fan_chart",
    "fan_chart_percentiles",
    "certificate_figures",
    "worst_cases",
    "loss_curves",
    "before_after",
    "tuning_comparison",
    "falsification_figure",
    "dose_figure",
    "spray_campaign_figure",
    "dose_comparison_figure",
]
