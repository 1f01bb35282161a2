//! The board side of the UDP protocol: a simulated motor board serving any [`Exoskeleton`] on
//! loopback, for tests and demos. The format and the exchange are documented on [`wire`].
//!
//! The board trusts one host at a time and only its fresh packets (see [`HostLink`]): a CRC
//! proves a datagram intact, not that it is new or from the controller. What it then applies is
//! held to the motor driver's own limits ([`Drive`]): a torque limit, a rate limit run on the
//! board's clock, and a command timeout (no command for `command_timeout_ms`: zero torque).

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::error::PlantError;
use crate::plant::Exoskeleton;
use crate::plant::drive::{Drive, DriveLimits};
use crate::udp::wire::{self, Packet};

/// Board-simulator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoardConfig {
    /// Where to listen; must be a loopback address.
    pub bind: SocketAddr,
    /// A host not heard for this long is released and the next sender becomes the host (a
    /// restarted controller reconnects); longer than `drive.command_timeout_ms`, so the motor
    /// is off by then.
    pub host_release_ms: u64,
    /// The motor driver's own limits: torque, rate, command timeout.
    pub drive: DriveLimits,
}

impl Default for BoardConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            host_release_ms: 1000,
            drive: DriveLimits::default(),
        }
    }
}

/// Faults to inject into a running board simulator (tests).
#[derive(Debug, Default)]
pub struct BoardFaults {
    /// Stop answering (the socket stays open).
    pub silent: AtomicBool,
    /// Answer with a corrupted CRC.
    pub corrupt_crc: AtomicBool,
}

/// Why the board refused a well-formed datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Not from the connected host.
    Foreign,
    /// A sequence number not after the host's last one: a replay or a reordered packet.
    Stale,
    /// A command value that is NaN or infinite.
    NotFinite,
}

/// Packets the board refused, by reason (wire-level rejects are not counted here).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct BoardRefusals {
    /// From an address other than the connected host.
    pub foreign: u64,
    /// Replayed or out-of-order sequence numbers.
    pub stale: u64,
    /// Commands with a non-finite value.
    pub not_finite: u64,
}

/// Whether `seq` comes after `last` in serial-number arithmetic (RFC 1982 on u32): the
/// counter may wrap, and anything up to 2^31 ahead is newer.
pub fn seq_is_after(seq: u32, last: u32) -> bool {
    let ahead = seq.wrapping_sub(last);
    ahead != 0 && ahead < 1 << 31
}

/// The connected host: the first sender heard, until it falls silent for the release time.
#[derive(Debug, Clone)]
pub struct HostLink {
    release: Duration,
    host: Option<(SocketAddr, u32, Instant)>,
}

impl HostLink {
    /// No host yet; a host silent for `release` is let go.
    pub fn new(release: Duration) -> Self {
        Self {
            release,
            host: None,
        }
    }

    /// The connected host's address.
    pub fn host(&self) -> Option<SocketAddr> {
        self.host.map(|(addr, ..)| addr)
    }

    /// Admit a datagram with `seq` from `from` at `now`, or say why not. Only admitted
    /// packets keep the host connected.
    pub fn admit(&mut self, from: SocketAddr, seq: u32, now: Instant) -> Result<(), Refusal> {
        if let Some((_, _, heard)) = self.host
            && now.duration_since(heard) > self.release
        {
            self.host = None;
        }
        match self.host {
            Some((addr, _, _)) if addr != from => Err(Refusal::Foreign),
            Some((_, last, _)) if !seq_is_after(seq, last) => Err(Refusal::Stale),
            _ => {
                self.host = Some((from, seq, now));
                Ok(())
            }
        }
    }
}

/// Counters shared between the board thread and its handle.
#[derive(Debug, Default)]
struct Counters {
    received: AtomicU64,
    expirations: AtomicU64,
    foreign: AtomicU64,
    stale: AtomicU64,
    not_finite: AtomicU64,
}

impl Counters {
    fn refused(&self, why: Refusal) {
        let counter = match why {
            Refusal::Foreign => &self.foreign,
            Refusal::Stale => &self.stale,
            Refusal::NotFinite => &self.not_finite,
        };
        counter.fetch_add(1, Ordering::SeqCst);
    }
}

/// A running board simulator thread.
#[derive(Debug)]
pub struct BoardHandle {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    faults: Arc<BoardFaults>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<()>>,
}

impl BoardHandle {
    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
    /// Fault injection switches (shared with the board thread).
    pub fn faults(&self) -> Arc<BoardFaults> {
        Arc::clone(&self.faults)
    }
    /// Packets accepted (valid, fresh, from the host).
    pub fn received(&self) -> u64 {
        self.counters.received.load(Ordering::SeqCst)
    }
    /// Times a command expired and the motor was disabled.
    pub fn expirations(&self) -> u64 {
        self.counters.expirations.load(Ordering::SeqCst)
    }
    /// Well-formed packets refused so far, by reason.
    pub fn refusals(&self) -> BoardRefusals {
        let c = &self.counters;
        BoardRefusals {
            foreign: c.foreign.load(Ordering::SeqCst),
            stale: c.stale.load(Ordering::SeqCst),
            not_finite: c.not_finite.load(Ordering::SeqCst),
        }
    }
    /// Whether the thread is still running.
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }
    /// Stop the thread and wait for it.
    pub fn stop(mut self) {
        self.shutdown();
    }
    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for BoardHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The board thread's state: the plant, the host link and the driver.
struct Board<P> {
    plant: P,
    socket: UdpSocket,
    link: HostLink,
    drive: Drive,
    faults: Arc<BoardFaults>,
    counters: Arc<Counters>,
    origin: Option<Instant>,
    seq: u32,
}

impl<P: Exoskeleton> Board<P> {
    fn plant_time(&self, now: Instant) -> f64 {
        self.origin
            .map_or(0.0, |o| now.duration_since(o).as_secs_f64())
    }

    /// Run the driver to `now`: its limited torque (or off, once the command expired) goes to
    /// the motor. Every pass of the serve loop does this, packets or not.
    fn drive(&mut self, now: Instant) {
        if self.origin.is_none() {
            return;
        }
        let t = self.plant_time(now);
        let Ok(s) = self.plant.read(t) else {
            return;
        };
        let (command, expired) = self.drive.update(t, s.theta_rad, s.omega_rad_s);
        if expired {
            self.counters.expirations.fetch_add(1, Ordering::SeqCst);
        }
        let _ = self.plant.command(command, t);
    }

    /// Apply an admitted packet; the seq to echo, or `None` when there is nothing to answer.
    fn apply(&mut self, packet: Packet, now: Instant) -> Option<u32> {
        let t = self.plant_time(now);
        match packet {
            Packet::Command { seq, command } => {
                if !command.is_finite() {
                    self.counters.refused(Refusal::NotFinite);
                    return None;
                }
                self.drive.accept(command, t);
                self.drive(now);
                Some(seq)
            }
            Packet::Heartbeat { seq } => Some(seq),
            Packet::State { .. } => None,
        }
    }

    fn answer(&mut self, echo: u32, to: SocketAddr, now: Instant) {
        if self.faults.silent.load(Ordering::SeqCst) {
            return;
        }
        let Ok(sensors) = self.plant.read(self.plant_time(now)) else {
            return;
        };
        self.seq = self.seq.wrapping_add(1);
        let mut out = [0u8; wire::MAX_LEN];
        let state = Packet::State {
            seq: self.seq,
            echo,
            sensors,
            expired: self.drive.expired(),
        };
        let len = wire::encode(&state, &mut out);
        if self.faults.corrupt_crc.load(Ordering::SeqCst) {
            out[len - 1] ^= 0xFF;
        }
        let _ = self.socket.send_to(&out[..len], to);
    }

    fn serve(&mut self, stop: &AtomicBool) {
        let mut buf = [0u8; 64];
        while !stop.load(Ordering::SeqCst) {
            let got = self.socket.recv_from(&mut buf);
            let now = Instant::now();
            self.drive(now);
            let Ok((n, from)) = got else { continue };
            let Ok(packet) = wire::decode(&buf[..n]) else {
                continue;
            };
            let seq = match packet {
                Packet::Command { seq, .. } | Packet::Heartbeat { seq } => seq,
                Packet::State { .. } => continue,
            };
            if let Err(why) = self.link.admit(from, seq, now) {
                self.counters.refused(why);
                continue;
            }
            self.counters.received.fetch_add(1, Ordering::SeqCst);
            self.origin.get_or_insert(now);
            if let Some(echo) = self.apply(packet, now) {
                self.answer(echo, from, now);
            }
        }
    }
}

/// Start a board simulator thread serving `plant` (its time starts at the first packet).
pub fn spawn_board<P: Exoskeleton + Send + 'static>(
    plant: P,
    config: BoardConfig,
) -> Result<BoardHandle, PlantError> {
    let bad = |message: &str| PlantError::BadDevice {
        device: config.bind.to_string(),
        message: message.into(),
    };
    if !config.bind.ip().is_loopback() {
        return Err(bad("the board simulator binds loopback only"));
    }
    if let Some(problem) = config.drive.problem() {
        return Err(bad(&problem));
    }
    if config.host_release_ms <= config.drive.command_timeout_ms {
        return Err(bad(
            "host_release_ms must exceed command_timeout_ms (the motor is off before another host may connect)",
        ));
    }
    let io = |source| PlantError::Io {
        addr: config.bind.to_string(),
        source,
    };
    let socket = UdpSocket::bind(config.bind).map_err(io)?;
    socket
        .set_read_timeout(Some(Duration::from_millis(2)))
        .map_err(io)?;
    let addr = socket.local_addr().map_err(io)?;
    let stop = Arc::new(AtomicBool::new(false));
    let faults = Arc::new(BoardFaults::default());
    let counters = Arc::new(Counters::default());
    let mut board = Board {
        plant,
        socket,
        link: HostLink::new(Duration::from_millis(config.host_release_ms)),
        drive: Drive::new(config.drive.clone()),
        faults: faults.clone(),
        counters: counters.clone(),
        origin: None,
        seq: 0,
    };
    let stop2 = stop.clone();
    let thread = std::thread::Builder::new()
        .name("board-sim".into())
        .spawn(move || board.serve(&stop2))
        .map_err(io)?;
    Ok(BoardHandle {
        addr,
        stop,
        faults,
        counters,
        thread: Some(thread),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_numbers_compare_across_the_wrap() {
        assert!(seq_is_after(2, 1));
        assert!(seq_is_after(0, u32::MAX), "the counter wrapped");
        assert!(seq_is_after(5, u32::MAX - 5));
        assert!(!seq_is_after(1, 1), "a replay is not after itself");
        assert!(!seq_is_after(1, 2));
        assert!(!seq_is_after(u32::MAX, 0), "just before the wrap is older");
        assert!(
            !seq_is_after(1 << 31, 0),
            "half the ring away is ambiguous: refused"
        );
    }

    #[test]
    fn the_first_sender_becomes_the_host_and_keeps_it_while_it_talks() {
        let (a, b): (SocketAddr, SocketAddr) = (
            "127.0.0.1:1000".parse().unwrap(),
            "127.0.0.1:2000".parse().unwrap(),
        );
        let mut link = HostLink::new(Duration::from_millis(1000));
        let t = Instant::now();
        assert_eq!(link.admit(a, 10, t), Ok(()));
        assert_eq!(link.admit(b, 11, t), Err(Refusal::Foreign));
        assert_eq!(link.admit(a, 10, t), Err(Refusal::Stale), "replayed");
        assert_eq!(link.admit(a, 9, t), Err(Refusal::Stale), "reordered");
        assert_eq!(link.admit(a, 12, t + Duration::from_millis(900)), Ok(()));
        // The refused sender never kept the host alive: 1.1 s after a's last packet b may connect.
        let later = t + Duration::from_millis(2001);
        assert_eq!(link.admit(b, 1, later), Ok(()));
        assert_eq!(link.host(), Some(b));
        assert_eq!(link.admit(a, 13, later), Err(Refusal::Foreign));
    }
}
