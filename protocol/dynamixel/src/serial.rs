//! A [`Bus`] on a real serial port (feature `serial`, the `serialport` crate without libudev):
//! 8 data bits, no parity, 1 stop bit, no flow control, as the servos expect, and the port's
//! input flushed before each request.
//!
//! Must not: pick a port or a baud rate on its own (they come from [`DynamixelBusConfig`]).
//! **Compiled and type-checked only: never opened against a real adapter.**

use std::io;
use std::time::Duration;

use crate::bus::{Bus, BusError};
use crate::config::DynamixelBusConfig;

/// The transport [`open`] gives a bus.
pub type SerialPort = Box<dyn serialport::SerialPort>;

/// The port's error as an `io::Error` of the same kind, holding the port's error itself.
fn to_io(e: serialport::Error) -> io::Error {
    let kind = match e.kind {
        serialport::ErrorKind::NoDevice => io::ErrorKind::NotFound,
        serialport::ErrorKind::InvalidInput => io::ErrorKind::InvalidInput,
        serialport::ErrorKind::Unknown => io::ErrorKind::Other,
        serialport::ErrorKind::Io(kind) => kind,
    };
    io::Error::new(kind, e)
}

/// Open the serial port of `config` and make a bus on it with `config`'s read timeout.
pub fn open(config: &DynamixelBusConfig) -> Result<Bus<SerialPort>, BusError> {
    config.validate()?;
    // The port's own timeout is only how long one `read` waits for a first byte; the bus's
    // deadline is `read_timeout_ms` over the whole exchange.
    let poll = config.read_timeout().min(Duration::from_millis(2));
    let port = serialport::new(config.port.as_str(), config.baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(poll)
        .open()
        .map_err(to_io)?;
    let mut bus = Bus::new(port, config.read_timeout())?;
    bus.set_input_flush(|port: &mut SerialPort| {
        port.clear(serialport::ClearBuffer::Input).map_err(to_io)
    });
    Ok(bus)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_port_is_an_io_error_and_a_bad_config_is_refused_first() {
        let missing = DynamixelBusConfig {
            port: "/dev/kubi-no-such-port".into(),
            ..Default::default()
        };
        match open(&missing) {
            Err(BusError::Io(e)) => {
                assert!(e.get_ref().is_some(), "the port's error is kept: {e}");
            }
            other => panic!("{other:?}"),
        }
        let bad = DynamixelBusConfig { baud: 0, ..missing };
        assert!(matches!(open(&bad), Err(BusError::Config(_))));
    }
}
