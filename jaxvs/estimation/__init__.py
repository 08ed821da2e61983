"""Pose, velocity and acceleration estimation: UKF pieces, the iterated UKO, the KF, the cascade."""

from . import cascade as cascade
from . import kf as kf
from . import ukf as ukf
from . import uko as uko
from .cascade import (
    Estimate as Estimate,
    EstimatorConfig as EstimatorConfig,
    EstimatorState as EstimatorState,
    default_estimator_config as default_estimator_config,
    init as init,
    step as step,
)
from .kf import KFState as KFState
from .ukf import UKFParams as UKFParams
from .uko import (
    UKOResult as UKOResult,
    broad_prior as broad_prior,
    initial_guess as initial_guess,
    uko_estimate as uko_estimate,
    uko_iterate as uko_iterate,
    uko_iterate_pose as uko_iterate_pose,
)
