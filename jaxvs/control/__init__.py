"""Sliding-mode control (gains, surface, switches, laws, Lyapunov tools, chattering), its adaptive-gain form and the classical PBVS baseline."""

from .chattering import (
    mean_abs_rate as mean_abs_rate,
    sign_change_frequency as sign_change_frequency,
    total_variation as total_variation,
)
from .lyapunov import (
    LyapunovReport as LyapunovReport,
    check_lyapunov as check_lyapunov,
    discrete_chatter_band as discrete_chatter_band,
    discrete_loop_gain as discrete_loop_gain,
    discrete_margin as discrete_margin,
    lyapunov as lyapunov,
    lyapunov_bound as lyapunov_bound,
    lyapunov_dot as lyapunov_dot,
    lyapunov_dot_fd as lyapunov_dot_fd,
    reaching_time_bound as reaching_time_bound,
    ultimate_bound as ultimate_bound,
    ultimate_error_bound as ultimate_error_bound,
)
from .gain_limits import DISCRETE_LAWS as DISCRETE_LAWS, GainLimits as GainLimits
from .lyapunov import discrete_rho_max as discrete_rho_max
from .smc import (
    AXES as AXES,
    BETA0_MIN as BETA0_MIN,
    N_AXES as N_AXES,
    PAPER_SURFACE_SCALE as PAPER_SURFACE_SCALE,
    SI_SURFACE_SCALE as SI_SURFACE_SCALE,
    DeadbandState as DeadbandState,
    Gains as Gains,
    RawGains as RawGains,
    SMCConfig as SMCConfig,
    SMCOutput as SMCOutput,
    apply_velocity_limit as apply_velocity_limit,
    deadband_init as deadband_init,
    deadband_step as deadband_step,
    implicit_law as implicit_law,
    law1 as law1,
    law2 as law2,
    paper_gains as paper_gains,
    sliding_surface as sliding_surface,
    smc_command as smc_command,
    smooth_deadband as smooth_deadband,
    softplus_inverse as softplus_inverse,
    switch as switch,
)
from .pbvs import (
    VISP_ADAPTIVE as VISP_ADAPTIVE,
    VISP_CONSTANT as VISP_CONSTANT,
    PBVSConfig as PBVSConfig,
    PBVSGains as PBVSGains,
    RawPBVSGains as RawPBVSGains,
    adaptive_gain as adaptive_gain,
    pbvs_command as pbvs_command,
)
from .adaptive import (
    AdaptiveGains as AdaptiveGains,
    AdaptiveSMC as AdaptiveSMC,
    AdaptiveState as AdaptiveState,
    RawAdaptiveGains as RawAdaptiveGains,
)
from ..names import LAWS as LAWS, SWITCHES as SWITCHES
from .protocol import (
    PBVS as PBVS,
    SMC as SMC,
    Controller as Controller,
    ControlOutput as ControlOutput,
    check_controller as check_controller,
    hold_state as hold_state,
    controller_boundary_layer as controller_boundary_layer,
    controller_has_surface as controller_has_surface,
    controller_lyapunov_bound as controller_lyapunov_bound,
    controller_surface as controller_surface,
)
from .registry import (
    ControllerEntry as ControllerEntry,
    controller_entry as controller_entry,
    controller_for_params as controller_for_params,
    make_controller as make_controller,
    register_controller as register_controller,
    registered_controllers as registered_controllers,
    resolve_controller as resolve_controller,
)
