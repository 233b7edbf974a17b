//! Holding the control loop's period against the wall clock, and running it at real-time
//! priority where the OS allows (issue #14: a real arm's 500 Hz loop must not wait behind the
//! camera's conversion or a build).
//!
//! - [`Pacer`]: tick `k` is due at `start + k · period`. The thread sleeps until `spin` before
//!   that, then spins (yielding) to the due time: Linux's sleep wakes ~50–100 µs late on an idle
//!   machine (timer slack) and later under load, a short spin takes the rest. A tick that comes
//!   more than a period late counts as an overrun; the schedule does not slip (the next tick is
//!   still due on the grid), so a late tick is followed by shorter ones, as a servo controller
//!   expects.
//! - [`promote_current_thread`]: `SCHED_FIFO` at the given priority (1–99). Without the right
//!   (`CAP_SYS_NICE`, or `ulimit -r` / `/etc/security/limits.conf` `rtprio`), it fails with a
//!   clear message; the agent then warns and runs at normal priority.
//!
//! Measured by `cargo bench -p kubi-robot --features test-support --bench control_jitter`
//! (docs/benchmarks.md).
//!
//! Must not: decide what runs in a tick, or sleep past a tick's due time.

use std::time::{Duration, Instant};

/// When the control loop's ticks are due.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    start: Instant,
    period: Duration,
    spin: Duration,
}

/// How a tick's wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// How late the tick was released after its due time (0 when on time).
    pub late: Duration,
    /// Later than a whole period.
    pub overrun: bool,
}

impl Pacer {
    /// Ticks every `period` from now; `spin` (0: none) before each due time is spun rather
    /// than slept.
    pub fn new(period: Duration, spin: Duration) -> Self {
        Self::starting_at(Instant::now(), period, spin)
    }

    pub fn starting_at(start: Instant, period: Duration, spin: Duration) -> Self {
        Pacer {
            start,
            period,
            spin: spin.min(period),
        }
    }

    /// When tick `k` is due.
    pub fn due(&self, k: u64) -> Instant {
        let ns = self.period.as_nanos().saturating_mul(u128::from(k));
        self.start + Duration::from_nanos(u64::try_from(ns).unwrap_or(u64::MAX))
    }

    /// Wait until tick `k` is due.
    pub fn wait(&self, k: u64) -> Wake {
        let due = self.due(k);
        let now = Instant::now();
        if due > now {
            let sleep = (due - now).saturating_sub(self.spin);
            if !sleep.is_zero() {
                std::thread::sleep(sleep);
            }
            while Instant::now() < due {
                std::thread::yield_now();
            }
            return Wake {
                late: Instant::now().saturating_duration_since(due),
                overrun: false,
            };
        }
        let late = now - due;
        Wake {
            late,
            overrun: late > self.period,
        }
    }
}

/// Run the calling thread under `SCHED_FIFO` at `priority` (1–99).
pub fn promote_current_thread(priority: u8) -> Result<(), String> {
    use thread_priority::unix::{
        RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    use thread_priority::{ThreadPriority, ThreadPriorityValue};
    let value = ThreadPriorityValue::try_from(priority.clamp(1, 99))
        .map_err(|e| format!("priority {priority}: {e}"))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| {
        format!(
            "SCHED_FIFO priority {priority} refused ({e}): give the agent CAP_SYS_NICE or an \
             rtprio limit (docs/hardware.md); running at normal priority"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_due_on_a_fixed_grid_and_a_late_tick_does_not_shift_it() {
        let t0 = Instant::now();
        let p = Pacer::starting_at(t0, Duration::from_millis(2), Duration::from_micros(200));
        assert_eq!(p.due(0), t0);
        assert_eq!(p.due(500), t0 + Duration::from_secs(1));
        // Tick 3 waited for: released at or after its due time.
        let w = p.wait(3);
        assert!(Instant::now() >= p.due(3));
        assert!(!w.overrun);
        // A tick long past (the thread was busy 10 periods): released at once, an overrun;
        // the grid stays where it was.
        std::thread::sleep(Duration::from_millis(25));
        let w = p.wait(4);
        assert!(w.overrun && w.late >= Duration::from_millis(15), "{w:?}");
        assert_eq!(p.due(5), t0 + Duration::from_millis(10));
    }

    #[test]
    fn real_time_priority_is_taken_or_refused_with_a_clear_message() {
        // On a thread of its own: a refused or granted policy stays on that thread.
        let r = std::thread::spawn(|| {
            let r = promote_current_thread(10);
            (r, thread_priority::unix::thread_schedule_policy())
        })
        .join()
        .unwrap();
        use thread_priority::unix::{RealtimeThreadSchedulePolicy, ThreadSchedulePolicy};
        let fifo = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
        match r {
            // Granted: the thread really runs under SCHED_FIFO.
            (Ok(()), policy) => assert_eq!(policy.ok(), Some(fifo)),
            // Refused: the thread kept its policy, and the message says what to grant.
            (Err(e), policy) => {
                assert!(e.contains("CAP_SYS_NICE"), "{e}");
                assert_ne!(policy.ok(), Some(fifo));
            }
        }
    }
}
