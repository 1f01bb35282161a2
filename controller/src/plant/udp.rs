//! A real transport for an embedded motor board: a small binary protocol over UDP (the host
//! side; the board simulator is in `board.rs`).
//!
//! The format and the exchange are documented on [`wire`].

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::error::PlantError;
use crate::plant::{Command, Exoskeleton, Sensors};

pub mod wire {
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
}

use wire::Packet;

/// Host-side transport settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UdpConfig {
    /// How long a read waits for its State.
    pub reply_timeout_ms: u64,
    /// Consecutive missed replies that mean the link is lost.
    pub max_missed: u32,
}

impl Default for UdpConfig {
    fn default() -> Self {
        // 5 ms is five ticks at 1 kHz; 20 misses (OpenExo counts 40 motor timeouts) tolerate
        // a scheduler hiccup but not a dead board.
        Self {
            reply_timeout_ms: 5,
            max_missed: 20,
        }
    }
}

/// The host side: an [`Exoskeleton`] over UDP.
#[derive(Debug)]
pub struct UdpExoskeleton {
    socket: UdpSocket,
    board: SocketAddr,
    config: UdpConfig,
    seq: u32,
    missed: u32,
    rejected: u64,
    expired: bool,
}

impl UdpExoskeleton {
    /// Parse `udp://HOST:PORT` into an address.
    pub fn parse_url(device: &str) -> Result<SocketAddr, PlantError> {
        let bad = |message: &str| PlantError::BadDevice {
            device: device.into(),
            message: message.into(),
        };
        let rest = device
            .strip_prefix("udp://")
            .ok_or_else(|| bad("expected udp://HOST:PORT"))?;
        rest.parse::<SocketAddr>()
            .map_err(|_| bad("expected udp://IP:PORT, e.g. udp://127.0.0.1:9000"))
    }

    /// Open a socket towards `board`.
    pub fn connect(board: SocketAddr, config: UdpConfig) -> Result<Self, PlantError> {
        let io = |source| PlantError::Io {
            addr: board.to_string(),
            source,
        };
        let local: SocketAddr = if board.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        }
        .parse()
        .expect("literal");
        let local = if board.ip().is_loopback() {
            SocketAddr::new(
                if board.is_ipv4() {
                    [127, 0, 0, 1].into()
                } else {
                    std::net::Ipv6Addr::LOCALHOST.into()
                },
                0,
            )
        } else {
            local
        };
        let socket = UdpSocket::bind(local).map_err(io)?;
        socket.connect(board).map_err(io)?;
        Ok(Self {
            socket,
            board,
            config,
            seq: 0,
            missed: 0,
            rejected: 0,
            expired: false,
        })
    }

    /// Datagrams rejected so far (bad CRC, header or length).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Whether the board reported its command expired in the last State.
    pub fn board_expired(&self) -> bool {
        self.expired
    }

    fn send(&mut self, packet: &Packet) -> Result<(), PlantError> {
        let mut buf = [0u8; wire::MAX_LEN];
        let n = wire::encode(packet, &mut buf);
        self.socket
            .send(&buf[..n])
            .map_err(|source| PlantError::Io {
                addr: self.board.to_string(),
                source,
            })?;
        Ok(())
    }

    fn next_seq(&mut self) -> u32 {
        self.seq = self.seq.wrapping_add(1);
        self.seq
    }

    fn miss(&mut self) -> PlantError {
        self.missed += 1;
        if self.missed >= self.config.max_missed {
            PlantError::LinkLost {
                addr: self.board.to_string(),
                missed: self.missed,
            }
        } else {
            PlantError::Timeout {
                addr: self.board.to_string(),
                timeout_ms: self.config.reply_timeout_ms,
            }
        }
    }
}

impl Exoskeleton for UdpExoskeleton {
    fn read(&mut self, _now_s: f64) -> Result<Sensors, PlantError> {
        let seq = self.next_seq();
        // A failed send (nothing listening: ICMP port unreachable) reads as a missed reply.
        if let Err(PlantError::Io { .. }) = self.send(&Packet::Heartbeat { seq }) {
            return Err(self.miss());
        }
        let deadline = Instant::now() + Duration::from_millis(self.config.reply_timeout_ms);
        let mut buf = [0u8; 64];
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(self.miss());
            }
            let _ = self.socket.set_read_timeout(Some(left));
            match self.socket.recv(&mut buf) {
                Ok(n) => match wire::decode(&buf[..n]) {
                    Ok(Packet::State {
                        echo,
                        sensors,
                        expired,
                        ..
                    }) if echo == seq => {
                        self.missed = 0;
                        self.expired = expired;
                        return Ok(sensors);
                    }
                    Ok(_) => {}
                    Err(_) => self.rejected += 1,
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Err(self.miss());
                }
                // ECONNREFUSED from an earlier send: the board is not there.
                Err(_) => return Err(self.miss()),
            }
        }
    }

    fn command(&mut self, command: Command, _now_s: f64) -> Result<(), PlantError> {
        let seq = self.next_seq();
        self.send(&Packet::Command { seq, command })
    }
}

#[cfg(test)]
mod tests {
    use super::wire::*;
    use super::*;
    use crate::plant::EStop;

    #[test]
    fn every_packet_kind_round_trips_through_the_wire_format() {
        let sensors = Sensors {
            theta_rad: 0.75,
            omega_rad_s: -1.5,
            current_a: 2.25,
            estop: EStop::Pressed,
        };
        for p in [
            Packet::Command {
                seq: 7,
                command: Command::Torque { tau_nm: -12.5 },
            },
            Packet::Command {
                seq: 8,
                command: Command::Position {
                    theta_rad: 0.5,
                    omega_rad_s: 0.25,
                },
            },
            Packet::Command {
                seq: u32::MAX,
                command: Command::Disable,
            },
            Packet::Heartbeat { seq: 9 },
            Packet::State {
                seq: 10,
                echo: 9,
                sensors,
                expired: true,
            },
        ] {
            let mut buf = [0u8; MAX_LEN];
            let n = encode(&p, &mut buf);
            // Lengths from the format table: 24, 12, 32 bytes.
            let expected = match p {
                Packet::Command { .. } => 24,
                Packet::Heartbeat { .. } => 12,
                Packet::State { .. } => 32,
            };
            assert_eq!(n, expected);
            assert_eq!(decode(&buf[..n]), Ok(p), "values chosen exact in f32");
        }
    }

    #[test]
    fn corrupted_or_foreign_datagrams_are_rejected() {
        let mut buf = [0u8; MAX_LEN];
        let n = encode(&Packet::Heartbeat { seq: 1 }, &mut buf);
        let mut bad = buf;
        bad[5] ^= 1;
        assert_eq!(decode(&bad[..n]), Err(Reject::Crc));
        bad = buf;
        bad[0] = b'X';
        assert_eq!(decode(&bad[..n]), Err(Reject::Header));
        assert_eq!(decode(&buf[..n - 1]), Err(Reject::Length));
        assert_eq!(decode(&buf[..3]), Err(Reject::Length));
    }

    #[test]
    fn urls_parse_or_say_what_is_expected() {
        assert_eq!(
            UdpExoskeleton::parse_url("udp://127.0.0.1:9000")
                .unwrap()
                .port(),
            9000
        );
        assert!(
            UdpExoskeleton::parse_url("tcp://x")
                .unwrap_err()
                .to_string()
                .contains("udp://")
        );
    }
}
