//! Time stamps: nanoseconds since the UNIX epoch from the system clock.
//!
//! Across machines these compare only as well as the clocks are synchronised (chrony/PTP);
//! latency numbers between hosts carry that error. Within one host they are exact.

use std::time::{SystemTime, UNIX_EPOCH};

/// Now, in ns since the UNIX epoch (0 if the clock is before 1970).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}
