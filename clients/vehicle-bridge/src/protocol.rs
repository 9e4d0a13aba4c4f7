//! The robot's UDP protocol (`api/robot-udp.md`): fixed-size little-endian datagrams
//! with a magic, a version, sequence numbers and a CRC-32.
//!
//! - [`CommandMsg`] (host → microcontroller, 36 bytes): wheel speed set-points, with
//!   the host's session nonce.
//! - [`TelemetryMsg`] (microcontroller → host, 52 bytes): encoder counts and IMU, with
//!   the robot's boot id.
//! - [`SeqTracker`]: accepts only newer sequence numbers (wrapping, RFC 1982 style)
//!   within one session, and starts over when the other side's session (boot id)
//!   changes — a reboot of either side resynchronizes at once.
//! - [`WheelOdometry`]: encoder counts → wheel angular speeds.
//!
//! Pure: no sockets here.

use std::f64::consts::TAU;

/// Protocol version carried in byte 2 (2: session nonce and boot id).
pub const VERSION: u8 = 2;
/// Magic of a command datagram: `"PC"`.
pub const COMMAND_MAGIC: [u8; 2] = *b"PC";
/// Magic of a telemetry datagram: `"PT"`.
pub const TELEMETRY_MAGIC: [u8; 2] = *b"PT";
/// Size of a command datagram, bytes.
pub const COMMAND_LEN: usize = 36;
/// Size of a telemetry datagram, bytes.
pub const TELEMETRY_LEN: usize = 52;
/// Command timeout the robot applies when a command says 0, ms.
pub const DEFAULT_TIMEOUT_MS: u16 = 200;

/// Command flag: brake now (speeds ignored).
pub const CMD_STOP: u8 = 0b0000_0001;
/// Telemetry flag: the wheels were stopped by the command timeout.
pub const TEL_TIMED_OUT: u8 = 0b0000_0001;
/// Telemetry flag: the IMU fields are valid.
pub const TEL_IMU_VALID: u8 = 0b0000_0010;
/// Telemetry flag: the last command asked to stop.
pub const TEL_STOPPED: u8 = 0b0000_0100;

/// Why a datagram was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Wrong length.
    #[error("datagram of {0} bytes, expected {1}")]
    Length(usize, usize),
    /// Wrong magic bytes.
    #[error("bad magic")]
    Magic,
    /// Unsupported version.
    #[error("unsupported protocol version {0}")]
    Version(u8),
    /// CRC mismatch.
    #[error("CRC mismatch")]
    Crc,
    /// A number is NaN or infinite.
    #[error("non-finite field")]
    NonFinite,
}

/// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320), as in zlib.
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
        }
    }
    !crc
}

/// A wheel command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandMsg {
    /// Flags ([`CMD_STOP`]).
    pub flags: u8,
    /// Sequence number (incremented per command, wraps).
    pub seq: u32,
    /// Host time of the command, s.
    pub t: f64,
    /// Left wheel angular speed set-point, rad/s (positive drives forward).
    pub left: f32,
    /// Right wheel angular speed set-point, rad/s.
    pub right: f32,
    /// The robot stops its wheels when no newer command arrives within this, ms
    /// (0: [`DEFAULT_TIMEOUT_MS`]).
    pub timeout_ms: u16,
    /// The host's session nonce: random per bridge start, the same for every command
    /// of that run. A new value tells the robot to restart its sequence tracking.
    pub session: u32,
}

impl CommandMsg {
    /// Encodes into the 36-byte datagram.
    pub fn encode(&self) -> [u8; COMMAND_LEN] {
        let mut b = [0u8; COMMAND_LEN];
        b[0..2].copy_from_slice(&COMMAND_MAGIC);
        b[2] = VERSION;
        b[3] = self.flags;
        b[4..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8..16].copy_from_slice(&self.t.to_le_bytes());
        b[16..20].copy_from_slice(&self.left.to_le_bytes());
        b[20..24].copy_from_slice(&self.right.to_le_bytes());
        b[24..26].copy_from_slice(&self.timeout_ms.to_le_bytes());
        b[28..32].copy_from_slice(&self.session.to_le_bytes());
        let crc = crc32(&b[..32]);
        b[32..36].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// Decodes a datagram.
    ///
    /// # Errors
    /// [`DecodeError`] for a wrong length, magic, version, CRC or a non-finite speed.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        check_frame(b, COMMAND_LEN, COMMAND_MAGIC)?;
        let m = Self {
            flags: b[3],
            seq: u32_at(b, 4),
            t: f64::from_le_bytes(b[8..16].try_into().unwrap_or_default()),
            left: f32_at(b, 16),
            right: f32_at(b, 20),
            timeout_ms: u16::from_le_bytes([b[24], b[25]]),
            session: u32_at(b, 28),
        };
        if !(m.left.is_finite() && m.right.is_finite()) {
            return Err(DecodeError::NonFinite);
        }
        Ok(m)
    }

    /// The effective timeout, s.
    pub fn timeout(&self) -> f64 {
        let ms = if self.timeout_ms == 0 {
            DEFAULT_TIMEOUT_MS
        } else {
            self.timeout_ms
        };
        ms as f64 / 1000.0
    }
}

/// A telemetry report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetryMsg {
    /// Flags ([`TEL_TIMED_OUT`], [`TEL_IMU_VALID`], [`TEL_STOPPED`]).
    pub flags: u8,
    /// Telemetry sequence number (wraps).
    pub seq: u32,
    /// `seq` of the last command applied.
    pub ack: u32,
    /// The robot's monotonic clock, µs.
    pub t_us: u64,
    /// Cumulative left encoder count (wraps as i32).
    pub enc_left: i32,
    /// Cumulative right encoder count.
    pub enc_right: i32,
    /// Body-frame forward specific force, m/s².
    pub ax: f32,
    /// Body-frame leftward specific force, m/s².
    pub ay: f32,
    /// Yaw rate, rad/s (CCW positive).
    pub wz: f32,
    /// Encoder counts per wheel revolution.
    pub ticks_per_rev: u32,
    /// The robot's boot id: random per power-up, the same for every report until the
    /// next. A new value tells the host that the robot rebooted (sequence numbers,
    /// encoder counts and clock start over).
    pub boot: u32,
}

impl TelemetryMsg {
    /// Encodes into the 52-byte datagram.
    pub fn encode(&self) -> [u8; TELEMETRY_LEN] {
        let mut b = [0u8; TELEMETRY_LEN];
        b[0..2].copy_from_slice(&TELEMETRY_MAGIC);
        b[2] = VERSION;
        b[3] = self.flags;
        b[4..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8..12].copy_from_slice(&self.ack.to_le_bytes());
        b[12..20].copy_from_slice(&self.t_us.to_le_bytes());
        b[20..24].copy_from_slice(&self.enc_left.to_le_bytes());
        b[24..28].copy_from_slice(&self.enc_right.to_le_bytes());
        b[28..32].copy_from_slice(&self.ax.to_le_bytes());
        b[32..36].copy_from_slice(&self.ay.to_le_bytes());
        b[36..40].copy_from_slice(&self.wz.to_le_bytes());
        b[40..44].copy_from_slice(&self.ticks_per_rev.to_le_bytes());
        b[44..48].copy_from_slice(&self.boot.to_le_bytes());
        let crc = crc32(&b[..48]);
        b[48..52].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// Decodes a datagram.
    ///
    /// # Errors
    /// [`DecodeError`] for a wrong length, magic, version, CRC, a non-finite IMU value
    /// (when flagged valid) or zero ticks per revolution.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        check_frame(b, TELEMETRY_LEN, TELEMETRY_MAGIC)?;
        let m = Self {
            flags: b[3],
            seq: u32_at(b, 4),
            ack: u32_at(b, 8),
            t_us: u64::from_le_bytes(b[12..20].try_into().unwrap_or_default()),
            enc_left: u32_at(b, 20) as i32,
            enc_right: u32_at(b, 24) as i32,
            ax: f32_at(b, 28),
            ay: f32_at(b, 32),
            wz: f32_at(b, 36),
            ticks_per_rev: u32_at(b, 40),
            boot: u32_at(b, 44),
        };
        let imu_ok = m.ax.is_finite() && m.ay.is_finite() && m.wz.is_finite();
        if (m.flags & TEL_IMU_VALID != 0 && !imu_ok) || m.ticks_per_rev == 0 {
            return Err(DecodeError::NonFinite);
        }
        Ok(m)
    }
}

fn check_frame(b: &[u8], len: usize, magic: [u8; 2]) -> Result<(), DecodeError> {
    if b.len() != len {
        return Err(DecodeError::Length(b.len(), len));
    }
    if b[0..2] != magic {
        return Err(DecodeError::Magic);
    }
    if b[2] != VERSION {
        return Err(DecodeError::Version(b[2]));
    }
    if crc32(&b[..len - 4]) != u32_at(b, len - 4) {
        return Err(DecodeError::Crc);
    }
    Ok(())
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

/// Accepts strictly newer sequence numbers, with wrap-around: `seq` is newer than
/// `last` when `seq − last (mod 2³²)` lies in `1..2³¹`. Numbers are compared within
/// one session of the sender ([`Self::accept_in`]): a datagram of another session (the
/// sender restarted) is accepted and starts the tracking over.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTracker {
    session: Option<u32>,
    last: Option<u32>,
}

impl SeqTracker {
    /// Whether `seq` of the sender's `session` is to be accepted: always when the
    /// session differs from the last accepted one (the sender restarted; `true` is
    /// returned and tracking starts over from `seq`), else when `seq` is newer.
    pub fn accept_in(&mut self, session: u32, seq: u32) -> bool {
        if self.session != Some(session) {
            self.session = Some(session);
            self.last = None;
        }
        self.accept(seq)
    }

    /// Whether `session` differs from the tracked one (the sender restarted); the
    /// tracker is not changed.
    pub fn is_new_session(&self, session: u32) -> bool {
        self.session.is_some_and(|s| s != session)
    }

    /// Whether `seq` is newer (within the current session); if so it becomes the last
    /// one.
    pub fn accept(&mut self, seq: u32) -> bool {
        let newer = match self.last {
            None => true,
            Some(last) => {
                let d = seq.wrapping_sub(last);
                d != 0 && d < 0x8000_0000
            }
        };
        if newer {
            self.last = Some(seq);
        }
        newer
    }

    /// The last accepted number.
    pub fn last(&self) -> Option<u32> {
        self.last
    }
}

/// Wheel angular speeds (rad/s) from successive telemetry reports: the encoder count
/// difference (wrapping) over the robot-clock time difference.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WheelOdometry {
    last: Option<(u64, i32, i32)>,
}

impl WheelOdometry {
    /// Feeds one (newer) report; `Some((left, right))` from the second report on.
    /// A report whose clock does not advance gives `None` (and is not kept).
    pub fn update(&mut self, m: &TelemetryMsg) -> Option<(f64, f64)> {
        let out = match self.last {
            Some((t0, l0, r0)) => {
                if m.t_us <= t0 {
                    return None;
                }
                let dt = (m.t_us - t0) as f64 * 1e-6;
                let per_tick = TAU / m.ticks_per_rev as f64;
                let dl = m.enc_left.wrapping_sub(l0) as f64 * per_tick;
                let dr = m.enc_right.wrapping_sub(r0) as f64 * per_tick;
                Some((dl / dt, dr / dt))
            }
            None => None,
        };
        self.last = Some((m.t_us, m.enc_left, m.enc_right));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn command_round_trip_and_corruption() {
        let c = CommandMsg {
            flags: CMD_STOP,
            seq: 0xFFFF_FFFE,
            t: 12.25,
            left: -3.5,
            right: 7.25,
            timeout_ms: 150,
            session: 0xDEAD_BEEF,
        };
        let b = c.encode();
        assert_eq!(b.len(), COMMAND_LEN);
        assert_eq!(CommandMsg::decode(&b).unwrap(), c);
        assert!((c.timeout() - 0.15).abs() < 1e-12);
        let mut bad = b;
        bad[17] ^= 0x40;
        assert_eq!(CommandMsg::decode(&bad), Err(DecodeError::Crc));
        assert_eq!(
            CommandMsg::decode(&b[..35]),
            Err(DecodeError::Length(35, 36))
        );
        let mut v1 = b;
        v1[2] = 1;
        assert_eq!(CommandMsg::decode(&v1), Err(DecodeError::Version(1)));
        let mut magic = b;
        magic[1] = b'T';
        assert_eq!(CommandMsg::decode(&magic), Err(DecodeError::Magic));
        let nan = CommandMsg {
            left: f32::NAN,
            ..c
        };
        assert_eq!(
            CommandMsg::decode(&nan.encode()),
            Err(DecodeError::NonFinite)
        );
        assert_eq!(CommandMsg { timeout_ms: 0, ..c }.timeout(), 0.2);
    }

    #[test]
    fn telemetry_round_trip() {
        let m = TelemetryMsg {
            flags: TEL_IMU_VALID,
            seq: 7,
            ack: 3,
            t_us: 1_234_567_890_123,
            enc_left: -5,
            enc_right: i32::MAX,
            ax: 0.5,
            ay: -0.25,
            wz: 1.5,
            ticks_per_rev: 1440,
            boot: 0x0102_0304,
        };
        assert_eq!(TelemetryMsg::decode(&m.encode()).unwrap(), m);
        let zero_ticks = TelemetryMsg {
            ticks_per_rev: 0,
            ..m
        };
        assert!(TelemetryMsg::decode(&zero_ticks.encode()).is_err());
    }

    #[test]
    fn sequence_numbers_wrap() {
        let mut s = SeqTracker::default();
        assert!(s.accept(0xFFFF_FFF0));
        assert!(!s.accept(0xFFFF_FFF0)); // duplicate
        assert!(!s.accept(0xFFFF_FF00)); // older
        assert!(s.accept(0xFFFF_FFFF));
        assert!(s.accept(2)); // wrapped
        assert!(!s.accept(0xFFFF_FFFF));
        assert_eq!(s.last(), Some(2));
    }

    #[test]
    fn a_reboot_of_the_sender_resynchronizes_at_once() {
        let mut s = SeqTracker::default();
        assert!(s.accept_in(7, 1_000_000));
        assert!(s.accept_in(7, 1_000_001));
        assert!(!s.accept_in(7, 5)); // old, same session
                                     // The sender rebooted: new session, counting from 1 again.
        assert!(s.is_new_session(8));
        assert!(s.accept_in(8, 1));
        assert!(!s.is_new_session(8));
        assert!(s.accept_in(8, 2));
        assert!(!s.accept_in(8, 2));
        assert_eq!(s.last(), Some(2));
    }

    #[test]
    fn odometry_from_wrapping_counts() {
        let mut o = WheelOdometry::default();
        let base = TelemetryMsg {
            flags: 0,
            seq: 0,
            ack: 0,
            t_us: 1_000_000,
            enc_left: i32::MAX - 10,
            enc_right: 100,
            ax: 0.0,
            ay: 0.0,
            wz: 0.0,
            ticks_per_rev: 1000,
            boot: 1,
        };
        assert_eq!(o.update(&base), None);
        let next = TelemetryMsg {
            t_us: 1_020_000,
            enc_left: (i32::MAX - 10).wrapping_add(40),
            enc_right: 80,
            ..base
        };
        let (l, r) = o.update(&next).unwrap();
        assert!((l - 40.0 * TAU / 1000.0 / 0.02).abs() < 1e-9);
        assert!((r + 20.0 * TAU / 1000.0 / 0.02).abs() < 1e-9);
        assert_eq!(o.update(&next), None); // clock did not advance
    }
}
