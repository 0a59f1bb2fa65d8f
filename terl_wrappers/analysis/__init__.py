"""Analysis of trained runs: robustness sweeps, trajectory compressibility, figures, tables, videos.

Each module is usable on its own and from the ``terl`` command (:mod:`terl_wrappers.cli`):

* :mod:`~terl_wrappers.analysis.robustness`: zero-shot evaluation under perturbations (the
  paper's mass, action noise and observation noise grids, or the stress grid of every
  perturbation of :mod:`~terl_wrappers.analysis.perturbations`), into a tidy, resumable CSV
  (:mod:`~terl_wrappers.analysis.robustness_store`), summarized as the paper's curves and
  tables (:mod:`~terl_wrappers.analysis.robustness_aggregation`);
* :mod:`~terl_wrappers.analysis.compression`: the paper's bzip2 compressibility of state-action
  trajectories;
* :mod:`~terl_wrappers.analysis.smoothness`: smoothness and regularity of action trajectories;
* :mod:`~terl_wrappers.analysis.plots`: learning curves, robustness curves, action trajectories,
  compression and smoothness bars (PNG and SVG);
* :mod:`~terl_wrappers.analysis.tables`: Markdown tables of scores, performance kept,
  compressibility and smoothness;
* :mod:`~terl_wrappers.analysis.comparison`: one method against another, per metric: the
  difference over seeds with a 90% CI, and whether it tells;
* :mod:`~terl_wrappers.analysis.video`: gait videos (MP4/GIF) and filmstrips.
"""

from terl_wrappers.analysis.comparison import (
    RunMetrics,
    check_evaluations,
    compare,
    comparison_table,
    restrict_to_common,
    run_metrics,
)
from terl_wrappers.analysis.compression import (
    compressed_size,
    measure_compressibility,
    normalized_sizes,
    read_compression,
    summarize_compression,
)
from terl_wrappers.analysis.perturbations import (
    ACTION_NOISE_SIGMAS,
    GRIDS,
    MASS_SCALES,
    OBSERVATION_NOISE_SIGMAS,
    PAPER_GRIDS,
    PERTURBATIONS,
    STRESS_GRIDS,
    STRESS_LEVELS,
    Perturbation,
    resolve_perturbations,
)
from terl_wrappers.analysis.plots import (
    plot_action_trajectories,
    plot_compression,
    plot_learning_curves,
    plot_robustness,
    plot_smoothness,
)
from terl_wrappers.analysis.robustness import evaluate_robustness
from terl_wrappers.analysis.robustness_aggregation import normalized_curves, performance_kept
from terl_wrappers.analysis.robustness_store import read_results
from terl_wrappers.analysis.runs import RunInfo, find_runs
from terl_wrappers.analysis.smoothness import (
    measure_smoothness,
    read_smoothness,
    smoothness_summary,
    summarize_smoothness,
)
from terl_wrappers.analysis.tables import (
    compression_table,
    performance_kept_table,
    scores_table,
    smoothness_table,
    write_tables,
)
from terl_wrappers.analysis.video import filmstrip, record_video, render_rollout

__all__ = [
    "ACTION_NOISE_SIGMAS",
    "GRIDS",
    "MASS_SCALES",
    "OBSERVATION_NOISE_SIGMAS",
    "PAPER_GRIDS",
    "PERTURBATIONS",
    "STRESS_GRIDS",
    "STRESS_LEVELS",
    "Perturbation",
    "RunInfo",
    "RunMetrics",
    "check_evaluations",
    "compare",
    "comparison_table",
    "compressed_size",
    "compression_table",
    "evaluate_robustness",
    "filmstrip",
    "find_runs",
    "measure_compressibility",
    "measure_smoothness",
    "normalized_curves",
    "normalized_sizes",
    "performance_kept",
    "performance_kept_table",
    "plot_action_trajectories",
    "plot_compression",
    "plot_learning_curves",
    "plot_robustness",
    "plot_smoothness",
    "read_compression",
    "read_results",
    "read_smoothness",
    "record_video",
    "render_rollout",
    "resolve_perturbations",
    "restrict_to_common",
    "run_metrics",
    "scores_table",
    "smoothness_summary",
    "smoothness_table",
    "summarize_compression",
    "summarize_smoothness",
    "write_tables",
]
