"""Gradient tuning of the sliding-mode gains through the batched closed-loop simulator."""

from ._tune import (
    ObjectiveWeights as ObjectiveWeights,
    TuneConfig as TuneConfig,
    TuneResult as TuneResult,
    TuneStep as TuneStep,
    config_hash as config_hash,
    gain_limits as gain_limits,
    make_problem as make_problem,
    objective_terms as objective_terms,
    TuningProblem as TuningProblem,
    TERMS as TERMS,
    NO_MISMATCH as NO_MISMATCH,
    TRAIN_MISMATCH as TRAIN_MISMATCH,
    TEST_MISMATCH as TEST_MISMATCH,
    make_dataset as make_dataset,
    objective as objective,
    objective_jit as objective_jit,
    tune as tune,
    TuningWarning as TuningWarning,
    OBJECTIVES as OBJECTIVES,
    run_cost_bound as run_cost_bound,
)
from ._cli import check_out as check_out, held_out as held_out, load_tune_config as load_tune_config, run_tune as run_tune
from ._baselines import BASELINE_METHODS as BASELINE_METHODS, gradient_free as gradient_free
