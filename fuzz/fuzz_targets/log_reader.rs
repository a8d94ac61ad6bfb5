//! Fuzz target: arbitrary bytes as an excavlog log. The reader must refuse what it cannot
//! read with an error, and replay must handle whatever it accepts (scores, open-loop
//! check, closed-loop baseline), never panic. `fuzz/run.sh` seeds the corpus with golden
//! logs cut to their first chunks (small inputs, so each run is fast), not the whole logs.

#![no_main]

use libfuzzer_sys::fuzz_target;
use replay::check::check;
use replay::closed::{counterfactual, PlantSetup};
use replay::counterfactual::baseline_controller;
use replay::Recording;

fuzz_target!(|data: &[u8]| {
    // Parsed once: the recording is built from the log the reader accepted.
    let Ok(log) = schema::Log::from_bytes(data) else {
        return;
    };
    let Ok(rec) = Recording::from_log(&log) else {
        return;
    };
    let _ = rec.run.scores();
    let Ok(mut ctl) = baseline_controller(&rec) else {
        return;
    };
    // Replay turns a panic of a controller or the plant into an error saying so: for the
    // fuzzer that is still a crash.
    let no_panic = |r: Result<(), replay::ReplayError>| {
        if let Err(e) = r {
            let e = e.to_string();
            assert!(!e.contains("panicked"), "{e}");
        }
    };
    no_panic(check(&rec, &mut ctl, "ran", 0.0).map(|_| ()));
    if rec.ticks().len() <= 2000 {
        if let Ok(setup) = PlantSetup::from_recording(&rec) {
            no_panic(counterfactual(&rec, &setup, &mut ctl).map(|_| ()));
            no_panic(replay::closed::fidelity(&rec, &setup).map(|_| ()));
        }
    }
});
