//! Closed-loop runs of a controller against a plant, tick by tick, producing a [`Trace`]
//! of every input, output, internal variable and plant state; and open-loop runs of a
//! recorded command sequence (plant fidelity).

use crate::machine::{Machine, SwingPlant};
use crate::scenario::{Scenario, ScenarioError};
use crate::swing::{PaperSwing, SwingState};
use controller::{Controller, Smc, TickInput, TickOutput};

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
    scenario.check_step(ctl.period())?;
    let mut plant = scenario.build_machine()?;
    finite(run_closed_loop(
        &mut plant,
        &mut ctl,
        scenario.last_tick(),
        |k| scenario.setpoint_at(k),
        on_tick,
    ))
}

/// The trace, or an error when the machine's state stopped being finite (parameters that
/// pass their ranges but that the model cannot integrate, e.g. a gear ratio of 1e50): a
/// simulated run of NaN is not a result.
fn finite(trace: Trace) -> Result<Trace, ScenarioError> {
    let bad = trace.ticks.iter().find(|r| {
        let s = &r.plant;
        ![s.x_c, s.w_c, s.x_l, s.w_l, s.x_a]
            .iter()
            .all(|x| x.is_finite())
    });
    match bad {
        None => Ok(trace),
        Some(r) => Err(ScenarioError::Invalid(format!(
            "the machine's state is not finite from t = {} s (tick {}) on: its parameters are \
             outside what the model can integrate",
            r.t, r.tick
        ))),
    }
}

/// How many runs [`simulate_batch`] interleaves on one thread: enough to hide the latency
/// of one substep's chain of divisions and square roots behind the others' work.
pub const BATCH_WIDTH: usize = 4;

/// One run of a batch: its controller, plant and records so far.
struct Lane {
    index: usize,
    ctl: Smc,
    plant: PaperSwing,
    last_tick: u64,
    substeps: usize,
    /// Command and substeps of the current period.
    u: f64,
    n_now: usize,
    ticks: Vec<TickRecord>,
}

/// Runs scenarios on the calling thread, [`BATCH_WIDTH`] at a time in lockstep, each
/// period advancing their `paper-swing` plants substep by substep in turn, so the
/// processor overlaps their (independent) dependency chains: several times the
/// throughput of one run after the other on one core, for a campaign of many runs.
///
/// Each result is bit for bit what [`simulate`] gives for that scenario (each run's own
/// operations are the same, in the same order); a scenario on another machine model runs
/// alone, through [`simulate`].
pub fn simulate_batch(scenarios: &[Scenario]) -> Vec<Result<Trace, ScenarioError>> {
    let mut out: Vec<Option<Result<Trace, ScenarioError>>> =
        (0..scenarios.len()).map(|_| None).collect();
    let mut lanes = Vec::with_capacity(BATCH_WIDTH);
    for (index, sc) in scenarios.iter().enumerate() {
        let built = sc.validate().and_then(|()| {
            let ctl = sc.build_controller()?;
            sc.check_step(ctl.period())?;
            let machine = sc.build_machine()?;
            Ok((ctl, machine))
        });
        match built {
            Err(e) => out[index] = Some(Err(e)),
            Ok((ctl, Machine::PaperSwing(plant))) => {
                let last_tick = sc.last_tick();
                lanes.push(Lane {
                    index,
                    substeps: (ctl.period() / plant.params().step).round() as usize,
                    ctl,
                    plant,
                    last_tick,
                    u: 0.0,
                    n_now: 0,
                    ticks: Vec::with_capacity(last_tick as usize + 1),
                });
                if lanes.len() == BATCH_WIDTH {
                    run_lanes(&mut lanes, scenarios, &mut out);
                }
            }
            Ok(_) => out[index] = Some(simulate(sc)),
        }
    }
    run_lanes(&mut lanes, scenarios, &mut out);
    out.into_iter()
        .map(|r| r.unwrap_or_else(|| Err(ScenarioError::Invalid("not run".to_string()))))
        .collect()
}

/// Runs the lanes to their ends in lockstep (as [`run_closed_loop`] runs one), moves their
/// traces to `out` and empties `lanes`.
fn run_lanes(
    lanes: &mut Vec<Lane>,
    scenarios: &[Scenario],
    out: &mut [Option<Result<Trace, ScenarioError>>],
) {
    let end = lanes.iter().map(|l| l.last_tick).max().unwrap_or(0);
    for k in 0..=end {
        let mut most = 0;
        for l in lanes.iter_mut() {
            if k > l.last_tick {
                l.n_now = 0;
                continue;
            }
            let period = l.ctl.period();
            let (p, v) = l.plant.read_sensors(period);
            let input = TickInput {
                p,
                v,
                p_d: scenarios[l.index].setpoint_at(k),
            };
            let out = l.ctl.tick(&input);
            l.ticks.push(TickRecord {
                tick: k,
                t: k as f64 * period,
                input,
                out,
                u_sent: out.u,
                plant: *l.plant.state(),
            });
            l.u = out.u;
            l.n_now = if k < l.last_tick { l.substeps } else { 0 };
            most = most.max(l.n_now);
        }
        // The plants' periods, substep by substep in turn: each plant sees exactly the
        // substeps `PaperSwing::advance` would give it.
        for j in 0..most {
            for l in lanes.iter_mut() {
                if j < l.n_now {
                    l.plant.substep(l.u);
                }
            }
        }
    }
    for l in lanes.drain(..) {
        out[l.index] = Some(finite(Trace {
            ticks: l.ticks,
            horizon: l.ctl.horizon(),
            period: l.ctl.period(),
        }));
    }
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
