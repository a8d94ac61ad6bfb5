//! Replay answers the question engineers ask before every trial: *what would this
//! modified controller have done on the runs we already have, and is it better or worse?*
//!
//! It reads any excavlog log (written by `excavlog sim`, by the recorder on the machine,
//! or by replay itself) and
//!
//! * [`check`]: feeds the recorded inputs open loop into a controller version and compares
//!   every output and internal variable with the log (bit-exact by default);
//! * [`closed`] and [`counterfactual`]: runs controller variants closed loop against the
//!   built-in plant configured from the log, writes each run as a log, and scores them
//!   ([`window`]) on the baseline's window, with the plant's fidelity on the log;
//! * [`sweep`]: parameter grids and Monte Carlo over the plant, in parallel;
//! * [`ci`]: the regression gate over the golden logs in `logs/` and their manifest;
//! * [`synthetic`]: recorder-style logs made in simulation, for tests (overrides, faults).
//!
//! Controller versions are addressed as `NAME@VERSION[,KEY=VALUE…]` ([`variants`]) and
//! built from the compiled-in registry on top of the parameters of the controller that
//! ran. The `excavlog replay` command line is in the binary (`src/cli/replay.rs`).
//!
//! Data flow: log → [`Recording`] (checked once) → engines → reports (text, JSON, CSV,
//! JUnit, markdown) and logs.

#![warn(missing_docs)]

pub mod check;
pub mod ci;
pub mod closed;
pub mod counterfactual;
pub mod error;
pub mod recording;
pub mod sweep;
pub mod synthetic;
pub mod variants;
pub mod window;

pub use error::{ReplayError, Result};
pub use recording::Recording;
