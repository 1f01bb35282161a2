//! A real transport for an embedded motor board: a small binary protocol over UDP (the host
//! side; the board simulator is in `board.rs`, the packets in `wire.rs`).
//!
//! The format and the exchange are documented on [`wire`].

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::error::PlantError;
use crate::plant::{Command, Exoskeleton, Sensors};

pub use super::wire;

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
