//! Where a bus is and how fast it runs: [`DynamixelBusConfig`] (TOML-loadable, every field has
//! a default).
//!
//! Must not: open anything (that is `serial::open`, feature `serial`).

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::bus::BusError;

/// Where a Dynamixel bus is and how fast it runs (TOML-loadable; every field has a default).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamixelBusConfig {
    /// Serial device of the USB adapter (U2D2 and the like), e.g. `/dev/ttyUSB0`.
    pub port: String,
    /// Baud rate: 57600 is the servos' factory default, GELLO builds often use 1000000; it must
    /// match the servos' Baud Rate item (address 8).
    pub baud: u32,
    /// How long one exchange (a request and all its replies) may take before it fails, in
    /// milliseconds. At 57600 baud a Sync Read of seven positions and its replies are ~125 bytes
    /// ≈ 22 ms on the wire, plus each servo's Return Delay Time (default 500 µs); at 1 Mbaud
    /// ≈ 1.3 ms.
    pub read_timeout_ms: u64,
}

impl Default for DynamixelBusConfig {
    fn default() -> Self {
        DynamixelBusConfig {
            port: "/dev/ttyUSB0".into(),
            baud: 57_600,
            read_timeout_ms: 50,
        }
    }
}

impl DynamixelBusConfig {
    /// The read timeout as a duration.
    pub fn read_timeout(&self) -> Duration {
        Duration::from_millis(self.read_timeout_ms)
    }

    /// A port name, a non-zero baud rate, a timeout of 1 ms … 10 s.
    pub fn validate(&self) -> Result<(), BusError> {
        if self.port.is_empty() {
            return Err(BusError::Config("port is empty".into()));
        }
        if self.baud == 0 {
            return Err(BusError::Config("baud is 0".into()));
        }
        if !(1..=10_000).contains(&self.read_timeout_ms) {
            return Err(BusError::Config(format!(
                "read_timeout_ms {} is not in 1..=10000",
                self.read_timeout_ms
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_config_defaults_and_validation() {
        let c: DynamixelBusConfig = toml::from_str("baud = 1000000").unwrap();
        assert_eq!(c.port, "/dev/ttyUSB0");
        assert_eq!(c.baud, 1_000_000);
        assert_eq!(c.read_timeout(), Duration::from_millis(50));
        c.validate().unwrap();
        assert!(toml::from_str::<DynamixelBusConfig>("bauds = 1").is_err());
        let bad = |c: DynamixelBusConfig| match c.validate() {
            Err(BusError::Config(msg)) => msg,
            other => panic!("{other:?}"),
        };
        let timeout = bad(DynamixelBusConfig {
            read_timeout_ms: 0,
            ..Default::default()
        });
        assert_eq!(timeout, "read_timeout_ms 0 is not in 1..=10000");
        assert_eq!(
            bad(DynamixelBusConfig {
                port: String::new(),
                ..Default::default()
            }),
            "port is empty"
        );
        assert_eq!(
            bad(DynamixelBusConfig {
                baud: 0,
                ..Default::default()
            }),
            "baud is 0"
        );
    }
}
