//! Closed-loop runs of a controller against a plant, tick by tick, producing a [`Trace`]
//! of every input, output, internal variable and plant state; and open-loop runs of a
//! recorded command sequence (plant fidelity).

use crate::machine::SwingPlant;
use crate::scenario::{Scenario, ScenarioError};
use crate::swing::SwingState;
use controller::{Controller, TickInput, TickOutput};

/// Everything about one controller tick of a simulated run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRecord {
    /// Tick index `k`.
    pub tick: u64,
    /// Time `t = k T` [s].
    pub t: f64,
    /// What the controller was given (measured `p`, `v` and the set-point).
    pub input: TickInput,
    /// What it computed.
    pub out: TickOutput,
    /// The command the plant received for the next period.
    pub u_sent: f64,
    /// The plant's true state at the tick, before the command is applied.
    pub plant: SwingState,
}

/// A simulated run.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// One record per tick, `k = 0..=K`.
    pub ticks: Vec<TickRecord>,
    /// The controller's predictor horizon `n` (for `pred_rmse`).
    pub horizon: usize,
    /// The controller period `T` [s].
    pub period: f64,
}

/// Runs `ctl` against `plant` (any [`SwingPlant`]) for ticks `0..=last_tick`, with the
/// set-point given per tick by `setpoint`. `on_tick` sees each record as it is made (for streaming to a log).
pub fn run_closed_loop<P: SwingPlant + ?Sized>(
    plant: &mut P,
    ctl: &mut dyn Controller,
    last_tick: u64,
    mut setpoint: impl FnMut(u64) -> f64,
    mut on_tick: impl FnMut(&TickRecord),
) -> Trace {
    let period = ctl.period();
    let mut ticks = Vec::with_capacity(last_tick as usize + 1);
    for k in 0..=last_tick {
        let (p, v) = plant.read_sensors(period);
        let input = TickInput {
            p,
            v,
            p_d: setpoint(k),
        };
        let out = ctl.tick(&input);
        let rec = TickRecord {
            tick: k,
            t: k as f64 * period,
            input,
            out,
            u_sent: out.u,
            plant: *plant.state(),
        };
        on_tick(&rec);
        ticks.push(rec);
        if k < last_tick {
            plant.advance(out.u, period);
        }
    }
    Trace {
        ticks,
        horizon: ctl.horizon(),
        period,
    }
}

/// Runs a scenario with its own controller and plant.
pub fn simulate(scenario: &Scenario) -> Result<Trace, ScenarioError> {
    simulate_with(scenario, |_| {})
}

/// Runs a scenario, calling `on_tick` for each record.
pub fn simulate_with(
    scenario: &Scenario,
    on_tick: impl FnMut(&TickRecord),
) -> Result<Trace, ScenarioError> {
    scenario.validate()?;
    let mut ctl = scenario.build_controller()?;
    let mut plant = scenario.build_machine()?;
    Ok(run_closed_loop(
        &mut plant,
        &mut ctl,
        scenario.last_tick(),
        |k| scenario.setpoint_at(k),
        on_tick,
    ))
}

/// Feeds a command sequence open loop into `plant` (command `k` held for period `k`),
/// returning the plant's true state and sensor reading at each tick `0..=commands.len()`.
pub fn run_open_loop<P: SwingPlant + ?Sized>(
    plant: &mut P,
    commands: &[f64],
    period: f64,
) -> Vec<(SwingState, (f64, f64))> {
    let mut out = Vec::with_capacity(commands.len() + 1);
    for u in commands {
        let sensors = plant.read_sensors(period);
        out.push((*plant.state(), sensors));
        plant.advance(*u, period);
    }
    let sensors = plant.read_sensors(period);
    out.push((*plant.state(), sensors));
    out
}
