//! SPEC §8.1 freshness on a bus whose frames carry this host's kernel receive
//! timestamps (SocketCAN): the control loop dates a frame by when it arrived, not by
//! when it was read, so a frame that waited in a queue is as old as it is.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use recorder::control::{arrival, Link, RealLink};
use recorder::{Bus, BusError, Frame};
use std::collections::VecDeque;
use std::time::Duration;

/// A bus that hands out frames stamped `age_ns` before the moment they are read.
struct Queued {
    frames: VecDeque<Frame>,
    age_ns: u64,
    local: bool,
}

impl Bus for Queued {
    fn send(&mut self, _: &Frame) -> Result<(), BusError> {
        Ok(())
    }
    fn recv(&mut self, _: Duration) -> Result<Option<Frame>, BusError> {
        let now = recorder::control::rt::realtime_ns();
        Ok(self
            .frames
            .pop_front()
            .map(|f| f.with_timestamp_ns(Some(now - self.age_ns))))
    }
    fn local_timestamps(&self) -> bool {
        self.local
    }
}

/// `(date, before, after)` of each frame: the loop times bracketing the wait.
fn dates(local: bool) -> Vec<(u64, u64, u64)> {
    let frames = (0..3)
        .map(|i| Frame::new(0x120, false, &[i; 8]).unwrap())
        .collect();
    let mut link = RealLink::new(Queued {
        frames,
        age_ns: 50_000_000,
        local,
    });
    // Well into the loop's clock, so 50 ms before now is after its start.
    std::thread::sleep(Duration::from_millis(100));
    let mut got = Vec::new();
    let before = link.now_ns();
    link.wait_until(before + 5_000_000, &mut |_, t| got.push(t))
        .unwrap();
    let after = link.now_ns();
    got.into_iter().map(|t| (t, before, after)).collect()
}

#[test]
fn a_queued_frame_is_dated_by_its_kernel_timestamp() {
    let got = dates(true);
    assert_eq!(got.len(), 3);
    for (t, before, after) in got {
        // Read between `before` and `after`, stamped 50 ms before it was read: never
        // dated later than 50 ms before `after`, nor (allowing 20 ms for the thread to be
        // descheduled between the stamp and the read) much earlier than `before` - 50 ms.
        assert!(
            t <= after - 50_000_000,
            "dated {} ns before `after`",
            after - t
        );
        assert!(
            t + 70_000_000 >= before,
            "dated {} ns before `before`",
            before - t
        );
    }
}

#[test]
fn timestamps_of_another_clock_are_not_used() {
    for (t, before, after) in dates(false) {
        assert!(
            before <= t && t <= after,
            "{t} outside the wait {before}..{after}"
        );
    }
}

#[test]
fn arrival_never_dates_a_frame_after_it_was_read() {
    assert_eq!(arrival(1_000, None, 5_000), 1_000);
    assert_eq!(arrival(1_000, Some(4_900), 5_000), 900);
    // A stamp in the future (clock step): age 0.
    assert_eq!(arrival(1_000, Some(9_000), 5_000), 1_000);
    // Older than the loop: the start of the loop, not an underflow.
    assert_eq!(arrival(1_000, Some(0), 5_000), 0);
}
