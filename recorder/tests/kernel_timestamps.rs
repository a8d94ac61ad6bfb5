//! SPEC §8.1 freshness on a bus whose frames carry this host's kernel receive
//! timestamps (SocketCAN): the control loop dates a frame by when it arrived, not by
//! when it was read, so a frame that waited in a queue is as old as it is.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use recorder::daemon::{arrival, Link, RealLink};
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
        let now = recorder::rt::realtime_ns();
        Ok(self
            .frames
            .pop_front()
            .map(|f| f.with_timestamp_ns(Some(now - self.age_ns))))
    }
    fn local_timestamps(&self) -> bool {
        self.local
    }
}

fn dates(local: bool) -> Vec<(u64, u64)> {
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
    let deadline = link.now_ns() + 5_000_000;
    link.wait_until(deadline, &mut |_, t| got.push(t)).unwrap();
    let after = link.now_ns();
    got.into_iter().map(|t| (t, after)).collect()
}

#[test]
fn a_queued_frame_is_dated_by_its_kernel_timestamp() {
    let got = dates(true);
    assert_eq!(got.len(), 3);
    for (t, after) in got {
        // Read within the 5 ms before `after`, stamped 50 ms before it was read.
        let age = after - t;
        assert!((50_000_000..56_000_000).contains(&age), "age {age} ns");
    }
}

#[test]
fn timestamps_of_another_clock_are_not_used() {
    for (t, after) in dates(false) {
        assert!(after - t < 6_000_000, "dated {} ns back", after - t);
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
