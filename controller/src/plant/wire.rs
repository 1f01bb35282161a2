//! Encoding and decoding of the packets.
//!
//! # Wire format (version 1), all integers and floats little-endian
//!
//! ```text
//! offset  size  field
//! 0       2     magic "GG" (0x47 0x47)
//! 2       1     version = 1
//! 3       1     kind: 1 = Command, 2 = Heartbeat (host -> board); 3 = State (board -> host)
//! 4       4     seq: u32, the sender's packet counter (wraps)
//! 8       N     payload, by kind (below)
//! 8+N     4     CRC-32 (IEEE 802.3 / ISO-HDLC polynomial, as zlib) of bytes 0 .. 8+N
//!
//! Command   (N = 12, 24 bytes): mode u8 (0 disable, 1 torque, 2 position), 3 bytes zero,
//!                               f32 value (tau_nm or theta_rad), f32 omega_rad_s (position; else 0)
//! Heartbeat (N = 0, 12 bytes):  keep-alive and state request
//! State     (N = 20, 32 bytes): u32 echo (seq of the packet answered), f32 theta_rad,
//!                               f32 omega_rad_s, f32 current_a, u8 flags
//!                               (bit 0 e-stop pressed, bit 1 command expired: motor off),
//!                               3 bytes zero
//! ```
//!
//! # Exchange
//! The board serves one host: the first sender it hears, until that host has been silent
//! for `host_release_ms`. It accepts from it only packets whose seq comes after the last
//! accepted one (serial-number arithmetic, RFC 1982, so the counter may wrap) and only
//! commands with finite values; anything else, a replay or another socket's packet, is
//! refused without an answer and counted. It answers every accepted Command and Heartbeat
//! with a State echoing its seq. The
//! host's `Exoskeleton::read` sends a Heartbeat and waits up to `reply_timeout_ms` for the
//! State that echoes it, skipping older States and packets that fail the magic, version, length
//! or CRC check (counted); `Exoskeleton::command` sends a Command without waiting. A read
//! that times out is a `PlantError::Timeout`; `max_missed` consecutive ones are
//! `PlantError::LinkLost` (the safety wrapper then ramps down). On the board, a command
//! older than `command_timeout_ms` expires: the motor is disabled and flag bit 1 set, so a host
//! that dies never leaves torque on.

use crate::plant::{Command, EStop, Sensors};

/// Packet magic.
pub const MAGIC: [u8; 2] = *b"GG";
/// Protocol version.
pub const VERSION: u8 = 1;
/// Header length (magic, version, kind, seq).
pub const HEADER_LEN: usize = 8;
/// CRC length.
pub const CRC_LEN: usize = 4;
/// Largest packet.
pub const MAX_LEN: usize = 32;
/// State flag: e-stop pressed.
pub const FLAG_ESTOP: u8 = 1;
/// State flag: the last command expired and the motor is off.
pub const FLAG_EXPIRED: u8 = 2;

/// A decoded packet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Packet {
    /// Host -> board command.
    Command {
        /// Sequence number.
        seq: u32,
        /// The command.
        command: Command,
    },
    /// Host -> board keep-alive / state request.
    Heartbeat {
        /// Sequence number.
        seq: u32,
    },
    /// Board -> host state.
    State {
        /// Sequence number.
        seq: u32,
        /// Seq of the packet answered.
        echo: u32,
        /// Sensors.
        sensors: Sensors,
        /// Whether the board's command expired.
        expired: bool,
    },
}

/// Why a datagram was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// Too short or the wrong length for its kind.
    Length,
    /// Not our magic or version.
    Header,
    /// Unknown kind or command mode.
    Kind,
    /// CRC mismatch.
    Crc,
}

fn put_f32(buf: &mut [u8], at: usize, v: f64) {
    buf[at..at + 4].copy_from_slice(&(v as f32).to_le_bytes());
}

fn get_f32(buf: &[u8], at: usize) -> f64 {
    f32::from_le_bytes(buf[at..at + 4].try_into().expect("4 bytes")) as f64
}

fn get_u32(buf: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(buf[at..at + 4].try_into().expect("4 bytes"))
}

/// Encode into `buf`; returns the length used.
pub fn encode(packet: &Packet, buf: &mut [u8; MAX_LEN]) -> usize {
    buf.fill(0);
    buf[0..2].copy_from_slice(&MAGIC);
    buf[2] = VERSION;
    let (kind, seq, payload) = match *packet {
        Packet::Command { seq, command } => {
            let (mode, a, b) = match command {
                Command::Disable => (0u8, 0.0, 0.0),
                Command::Torque { tau_nm } => (1, tau_nm, 0.0),
                Command::Position {
                    theta_rad,
                    omega_rad_s,
                } => (2, theta_rad, omega_rad_s),
            };
            buf[8] = mode;
            put_f32(buf, 12, a);
            put_f32(buf, 16, b);
            (1u8, seq, 12)
        }
        Packet::Heartbeat { seq } => (2, seq, 0),
        Packet::State {
            seq,
            echo,
            sensors,
            expired,
        } => {
            buf[8..12].copy_from_slice(&echo.to_le_bytes());
            put_f32(buf, 12, sensors.theta_rad);
            put_f32(buf, 16, sensors.omega_rad_s);
            put_f32(buf, 20, sensors.current_a);
            let estop = if sensors.estop == EStop::Pressed {
                FLAG_ESTOP
            } else {
                0
            };
            buf[24] = estop | if expired { FLAG_EXPIRED } else { 0 };
            (3, seq, 20)
        }
    };
    buf[3] = kind;
    buf[4..8].copy_from_slice(&seq.to_le_bytes());
    let end = HEADER_LEN + payload;
    let crc = crc32fast::hash(&buf[..end]);
    buf[end..end + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    end + CRC_LEN
}

/// Decode and check a datagram.
pub fn decode(bytes: &[u8]) -> Result<Packet, Reject> {
    if bytes.len() < HEADER_LEN + CRC_LEN {
        return Err(Reject::Length);
    }
    if bytes[0..2] != MAGIC || bytes[2] != VERSION {
        return Err(Reject::Header);
    }
    let payload = match bytes[3] {
        1 => 12,
        2 => 0,
        3 => 20,
        _ => return Err(Reject::Kind),
    };
    if bytes.len() != HEADER_LEN + payload + CRC_LEN {
        return Err(Reject::Length);
    }
    let end = HEADER_LEN + payload;
    if crc32fast::hash(&bytes[..end]) != get_u32(bytes, end) {
        return Err(Reject::Crc);
    }
    let seq = get_u32(bytes, 4);
    Ok(match bytes[3] {
        1 => {
            let command = match bytes[8] {
                0 => Command::Disable,
                1 => Command::Torque {
                    tau_nm: get_f32(bytes, 12),
                },
                2 => Command::Position {
                    theta_rad: get_f32(bytes, 12),
                    omega_rad_s: get_f32(bytes, 16),
                },
                _ => return Err(Reject::Kind),
            };
            Packet::Command { seq, command }
        }
        2 => Packet::Heartbeat { seq },
        _ => Packet::State {
            seq,
            echo: get_u32(bytes, 8),
            sensors: Sensors {
                theta_rad: get_f32(bytes, 12),
                omega_rad_s: get_f32(bytes, 16),
                current_a: get_f32(bytes, 20),
                estop: if bytes[24] & FLAG_ESTOP != 0 {
                    EStop::Pressed
                } else {
                    EStop::Released
                },
            },
            expired: bytes[24] & FLAG_EXPIRED != 0,
        },
    })
}
