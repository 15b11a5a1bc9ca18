"""quadswitch_jax: switched adaptive robust control of a payload-switching quadrotor in JAX.

Sankaranarayanan & Roy, "Introducing Switched Adaptive Control for Quadrotors for Vertical
Operations". The modelling choices are in docs/model.md, the layout in docs/architecture.md.
"""

from quadswitch_jax.controllers import (
    CONTROLLERS,
    Controller,
    ControlOutput,
    Measurement,
    PIDState,
)
from quadswitch_jax.controllers.baselines import BaselineGains
from quadswitch_jax.core.linalg import (
    lyapunov_blocks,
    lyapunov_bounds,
    lyapunov_matrix,
    safe_norm,
)
from quadswitch_jax.core.metrics import STANDARD, Metrics, Observer, Sample, rms_error
from quadswitch_jax.core.params import (
    DisturbanceParams,
    GainParams,
    PhysicalPlausibilityWarning,
    ReferenceParams,
    Scenario,
    SimConfig,
    VehicleParams,
    as_dtype,
)
from quadswitch_jax.core.profiles import mission_schedule
from quadswitch_jax.core.rollout import (
    Record,
    RolloutResult,
    batch_in_axes,
    initial_state,
    rollout,
    rollout_batch,
    rollout_jit,
    simulate,
    step,
)
from quadswitch_jax.core.state import (
    AdaptiveState,
    ClosedLoopState,
    PlantState,
    init_state,
)
from quadswitch_jax.core.switching import (
    DEFAULT_CHATTER_BOUND,
    Schedule,
    active_mode,
    adt_threshold,
    average_dwell_time,
    finite_switch_times,
    make_schedule,
    satisfies_definition1,
    schedule_average_dwell_time,
)
from quadswitch_jax.core.validation import (
    invalid_variants,
    validate,
    validate_config,
    validate_options,
    validate_scenario,
)
from quadswitch_jax.realism.actuation import ActuatorParams
from quadswitch_jax.realism.lateral import LateralParams
from quadswitch_jax.realism.sensing import SensorParams
from quadswitch_jax.scenarios import (
    PRESETS,
    paper_config,
    paper_scenario,
    vertical_operation_config,
    vertical_operation_scenario,
)
from quadswitch_jax.sweep import (
    SWEEP,
    Dist,
    Payload,
    PayloadModel,
    ScheduleSpec,
    SweepMetrics,
    SweepResult,
    SweepSpec,
    load_spec,
    make_observer,
    resimulate,
    run_sweep,
    sample_variants,
    spec_from_dict,
    spec_to_dict,
    summarize,
    validate_spec,
    wilson_interval,
    write_outputs,
)
from quadswitch_jax.tune import (
    CostWeights,
    MissionWeights,
    TuneResult,
    TuneSettings,
    batch_loss,
    step_size_check,
    to_gains,
    to_unconstrained,
    tracking_observer,
    tune_config,
)
from quadswitch_jax.tune import tune as tune_gains

__version__ = "0.1.0"
