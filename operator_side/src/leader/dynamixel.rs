//! The GELLO-style leader arm on a Dynamixel Protocol 2.0 bus ([`DynamixelLeader`]): one Sync
//! Read of Present Position for the six joint servos and the gripper servo per read, the raw
//! ticks turned into UR5 joints and a gripper value with a [`LeaderCalibration`].
//!
//! The protocol (codec, bus client, X-series control table, bus settings) is the `kubi-dynamixel`
//! crate; the names the leader's users need are re-exported here. The transport is any
//! `Read + Write`; with the cargo feature `dynamixel`, [`DynamixelLeader::open`] opens a real
//! serial port. **Never run on hardware** (docs/operator.md says what was tested).
//!
//! Must not: speak the protocol itself (that is `kubi-dynamixel`), or move the servos: a passive
//! leader only reads; torque stays as it is unless [`DynamixelLeader::set_torque`] is called.

use std::fmt;
use std::io::{self, Read, Write};
use std::time::Duration;

use kubi_dynamixel::{Bus, BusError, sync_read_present_position};

pub use kubi_dynamixel::{
    ADDR_PRESENT_POSITION, ADDR_TORQUE_ENABLE, BusStats, CodecError, DynamixelBusConfig,
    LEN_PRESENT_POSITION, MAX_ID, PingInfo, StatusError, StatusErrorKind, TICKS_PER_REV,
};

use super::{ARM_JOINTS, LeaderArm, LeaderCalibration, LeaderError, LeaderSample};

/// A GELLO-style leader arm on a Dynamixel Protocol 2.0 bus.
///
/// Each [`LeaderArm::read`] sends one Sync Read of Present Position for the seven servos of the
/// calibration (six joints, then the gripper) and waits, up to the read timeout, for their seven
/// status packets. Garbage on the line and an adapter echoing our request are skipped; a servo
/// that answers with an error fails the read at once ([`LeaderError::ServoStatus`]); a servo that
/// does not answer fails it at the timeout ([`LeaderError::Timeout`], or the last
/// [`LeaderError::Packet`] if corrupted bytes were seen). Torque is left as it is: a passive
/// GELLO arm keeps it off ([`DynamixelLeader::set_torque`] switches it).
///
/// The transport `T` is anything `Read + Write` (see [`kubi_dynamixel::Bus`] for what its `read`
/// should do). **Never run on real servos.**
pub struct DynamixelLeader<T> {
    bus: Bus<T>,
    calibration: LeaderCalibration,
    ids: [u8; ARM_JOINTS + 1],
    sync_read: Vec<u8>,
}

impl<T> fmt::Debug for DynamixelLeader<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("DynamixelLeader")
            .field("ids", &self.ids)
            .field("read_timeout", &self.bus.read_timeout())
            .field("stats", &self.bus.stats())
            .finish_non_exhaustive()
    }
}

/// Status packets of a position read: error byte + 4 data bytes, with room for stuffing.
const POSITION_REPLY_MAX_LENGTH: u16 = 32;

/// A bus error as the leader reports it (same variants, same words).
impl From<BusError> for LeaderError {
    fn from(e: BusError) -> Self {
        match e {
            BusError::Io(e) => LeaderError::Io(e),
            BusError::Timeout { missing, waited } => LeaderError::Timeout { missing, waited },
            BusError::Packet(e) => LeaderError::Packet(e),
            BusError::ServoStatus { id, status } => LeaderError::ServoStatus { id, status },
            BusError::Config(msg) => LeaderError::Config(msg),
        }
    }
}

impl<T: Read + Write> DynamixelLeader<T> {
    /// A leader on an open transport. Checks the calibration and prepares the Sync Read.
    pub fn new(
        transport: T,
        calibration: LeaderCalibration,
        read_timeout: Duration,
    ) -> Result<Self, LeaderError> {
        calibration.validate()?;
        Self::build(Bus::new(transport, read_timeout)?, calibration).map_err(LeaderError::from)
    }

    /// A leader on a bus made elsewhere (e.g. `kubi_dynamixel::serial::open`). Checks the
    /// calibration and prepares the Sync Read; bounds the bus's replies to position reads.
    pub fn with_bus(bus: Bus<T>, calibration: LeaderCalibration) -> Result<Self, LeaderError> {
        calibration.validate()?;
        Self::build(bus, calibration).map_err(LeaderError::from)
    }

    /// The leader on `bus` for a validated `calibration`.
    fn build(mut bus: Bus<T>, calibration: LeaderCalibration) -> Result<Self, CodecError> {
        let ids = calibration.servo_ids();
        let sync_read = sync_read_present_position(&ids)?;
        bus.set_max_reply_length(POSITION_REPLY_MAX_LENGTH);
        Ok(DynamixelLeader {
            bus,
            calibration,
            ids,
            sync_read,
        })
    }

    /// Raw Present Position of the seven servos, in [`LeaderCalibration::servo_ids`] order.
    pub fn read_positions(&mut self) -> Result<[i32; ARM_JOINTS + 1], LeaderError> {
        let replies = self.bus.exchange(&self.sync_read, &self.ids)?;
        let mut raw = [0i32; ARM_JOINTS + 1];
        for (slot, reply) in raw.iter_mut().zip(replies) {
            *slot = reply.i32_le()?;
        }
        Ok(raw)
    }

    /// Switch torque on or off on all seven servos (one Write each, each acknowledged).
    pub fn set_torque(&mut self, on: bool) -> Result<(), LeaderError> {
        for id in self.ids {
            self.bus.write(id, ADDR_TORQUE_ENABLE, &[u8::from(on)])?;
        }
        Ok(())
    }

    /// Ping one servo: is it there, and what is it.
    pub fn ping(&mut self, id: u8) -> Result<PingInfo, LeaderError> {
        Ok(self.bus.ping(id)?)
    }

    /// Flush the transport's input before each request (a serial port's input buffer), so
    /// that a late reply to an earlier request is not read as an answer to the new one.
    /// [`DynamixelLeader::open`] has this set for serial ports.
    pub fn set_input_flush(&mut self, flush: fn(&mut T) -> io::Result<()>) {
        self.bus.set_input_flush(flush);
    }

    /// What the bus has done so far.
    pub fn stats(&self) -> BusStats {
        self.bus.stats()
    }

    /// The calibration in use.
    pub fn calibration(&self) -> &LeaderCalibration {
        &self.calibration
    }

    /// The transport.
    pub fn bus_mut(&mut self) -> &mut T {
        self.bus.transport_mut()
    }

    /// Give the transport back.
    pub fn into_inner(self) -> T {
        self.bus.into_inner()
    }
}

impl<T: Read + Write> LeaderArm for DynamixelLeader<T> {
    fn read(&mut self, now_ns: u64) -> Result<LeaderSample, LeaderError> {
        let raw = self.read_positions()?;
        self.calibration.apply(&raw, now_ns)
    }
}

#[cfg(feature = "dynamixel")]
impl DynamixelLeader<kubi_dynamixel::serial::SerialPort> {
    /// Open the serial port of `config` (8 data bits, no parity, 1 stop bit, no flow control, as
    /// the servos expect; `kubi_dynamixel::serial::open`) and make a leader on it. Before each
    /// request the port's input buffer is flushed, so a late reply to an earlier request is
    /// never read as a new one.
    ///
    /// Compiled and type-checked only: never opened against a real adapter.
    pub fn open(
        config: &DynamixelBusConfig,
        calibration: LeaderCalibration,
    ) -> Result<Self, LeaderError> {
        Self::with_bus(kubi_dynamixel::serial::open(config)?, calibration)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::leader::tests::EXAMPLE_TOML;
    use kubi_dynamixel::Instruction;
    use kubi_dynamixel::sim::SimBus;

    /// Positions of the seven servos (ids 1..=7) and the joints the example calibration gives.
    const RAW: [i32; 7] = [2048, 2048 + 1024, 1024, 3072, 2048 - 512, 4096 + 2048, 1930];

    fn leader(bus: SimBus) -> DynamixelLeader<SimBus> {
        let calibration = LeaderCalibration::from_toml_str(EXAMPLE_TOML).unwrap();
        DynamixelLeader::new(bus, calibration, Duration::from_millis(30)).unwrap()
    }

    fn sim() -> SimBus {
        let ids: Vec<(u8, i32)> = (1..=7).zip(RAW).collect();
        SimBus::with_positions(&ids).unwrap()
    }

    fn expected_joints() -> [f64; 6] {
        let c = LeaderCalibration::from_toml_str(EXAMPLE_TOML).unwrap();
        std::array::from_fn(|i| c.joint_rad(i, RAW[i]))
    }

    #[test]
    fn leader_reads_calibrated_joints_and_gripper_through_the_codec() {
        let mut arm = leader(sim());
        let s = arm.read(123_456).unwrap();
        assert_eq!(s.stamp_ns, 123_456);
        for (got, want) in s.joints.iter().zip(expected_joints()) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        // Joint 0: π − π = 0; joint 2 (sign −1): −π/2 + π = π/2.
        assert!(s.joints[0].abs() < 1e-12);
        assert!((s.joints[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((s.gripper - 0.5).abs() < 1e-12);
        let cmd = s.to_command().unwrap();
        assert_eq!(cmd.arm_joints, Some(s.joints));
        assert_eq!(cmd.neck, None);
        // What went over the wire was one Sync Read for ids 1..=7.
        let bus = arm.into_inner();
        let requests = bus.requests();
        assert_eq!(requests.len(), 1);
        assert_eq!(requests[0].instruction, Instruction::SyncRead.code());
        // Present Position (132 = 0x84), 4 bytes.
        assert_eq!(&requests[0].payload[..4], &[0x84, 0, 4, 0]);
        assert_eq!(&requests[0].payload[4..], &[1, 2, 3, 4, 5, 6, 7]);
    }

    #[test]
    fn leader_copes_with_echo_noise_and_byte_by_byte_arrival() {
        let mut bus = sim();
        bus.echo = true;
        bus.noise = vec![0x00, 0xFF, 0x13, 0xFF, 0xFF, 0x42];
        bus.max_chunk = 1;
        // A position whose bytes are FF FF FD 00: the reply is stuffed.
        bus.set_present_position(4, i32::from_le_bytes([0xFF, 0xFF, 0xFD, 0x00]));
        let mut arm = leader(bus);
        for t in 0..3 {
            let s = arm.read(t).unwrap();
            let c = arm.calibration().clone();
            assert!((s.joints[3] - c.joint_rad(3, 0x00FD_FFFF)).abs() < 1e-9);
        }
        let stats = arm.stats();
        assert_eq!(stats.transactions, 3);
        assert_eq!(stats.status_packets, 21);
        assert_eq!(stats.echoes, 3);
        assert!(stats.discarded_bytes >= 18, "{stats:?}");
    }

    #[test]
    fn silent_servo_times_out_naming_it_and_the_next_read_recovers() {
        let mut bus = sim();
        bus.silent.insert(5);
        let mut arm = leader(bus);
        match arm.read(0) {
            Err(LeaderError::Timeout { missing, waited }) => {
                assert_eq!(missing, vec![5]);
                assert!(waited >= Duration::from_millis(30));
            }
            other => panic!("{other:?}"),
        }
        arm.bus_mut().silent.clear();
        assert!(arm.read(1).is_ok());
        assert_eq!(arm.stats().timeouts, 1);
    }

    #[test]
    fn servo_error_status_fails_the_read() {
        let mut bus = sim();
        bus.error.insert(3, 0x01);
        let mut arm = leader(bus);
        match arm.read(0) {
            Err(LeaderError::ServoStatus { id: 3, status }) => {
                assert_eq!(status.kind(), Some(StatusErrorKind::ResultFail));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(arm.stats().status_packets, 2); // ids 1 and 2 came before 3's error
        // The replies of 4..=7 are still on the line: flushing input drops them.
        arm.set_input_flush(|bus: &mut SimBus| {
            bus.clear_input();
            Ok(())
        });
        // The alert bit alone is counted, not fatal.
        arm.bus_mut().error.insert(3, 0x80);
        assert!(arm.read(1).is_ok());
        let stats = arm.stats();
        assert_eq!((stats.alerts, stats.status_packets), (1, 9));
    }

    #[test]
    fn corrupted_reply_is_a_packet_error() {
        let mut bus = sim();
        bus.corrupt = Some(6);
        let mut arm = leader(bus);
        match arm.read(0) {
            Err(LeaderError::Packet(CodecError::Crc { .. })) => {}
            other => panic!("{other:?}"),
        }
        assert!(arm.stats().codec_errors >= 1);
    }

    #[test]
    fn closed_bus_is_an_io_error() {
        let mut bus = sim();
        bus.silent.extend(1..=7);
        bus.closed = true;
        let mut arm = leader(bus);
        assert!(matches!(arm.read(0), Err(LeaderError::Io(_))));
    }

    #[test]
    fn torque_and_ping_round_trip() {
        let mut arm = leader(sim());
        arm.set_torque(true).unwrap();
        assert!((1..=7).all(|id| arm.bus_mut().torque_enabled(id) == Some(true)));
        arm.set_torque(false).unwrap();
        assert!((1..=7).all(|id| arm.bus_mut().torque_enabled(id) == Some(false)));
        assert_eq!(
            arm.ping(2).unwrap(),
            PingInfo {
                model: 1200,
                firmware: 0x2E
            }
        );
        assert!(matches!(arm.ping(42), Err(LeaderError::Timeout { .. })));
    }

    #[test]
    fn bus_config_errors_are_leader_errors_and_a_zero_timeout_is_refused() {
        // The settings themselves are tested in kubi-dynamixel; here, how the leader reports them.
        let bad = DynamixelBusConfig {
            read_timeout_ms: 0,
            ..Default::default()
        };
        let e = LeaderError::from(bad.validate().unwrap_err());
        assert!(matches!(e, LeaderError::Config(_)), "{e}");
        assert_eq!(
            e.to_string(),
            "leader configuration: read_timeout_ms 0 is not in 1..=10000"
        );
        let calibration = LeaderCalibration::from_toml_str(EXAMPLE_TOML).unwrap();
        assert!(matches!(
            DynamixelLeader::new(sim(), calibration, Duration::ZERO),
            Err(LeaderError::Config(_))
        ));
    }
}
