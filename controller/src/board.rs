//! The board side of the UDP protocol: a simulated motor board serving any [`Exoskeleton`] on
//! loopback, for tests and demos. The format and the exchange are documented on [`wire`].

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::error::PlantError;
use crate::plant::{Command, Exoskeleton};
use crate::udp::wire::{self, Packet};

/// Board-simulator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoardConfig {
    /// Where to listen; must be a loopback address.
    pub bind: SocketAddr,
    /// A command older than this disables the motor.
    pub command_timeout_ms: u64,
}

impl Default for BoardConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            command_timeout_ms: 100,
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

/// A running board simulator thread.
#[derive(Debug)]
pub struct BoardHandle {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    faults: Arc<BoardFaults>,
    received: Arc<AtomicU64>,
    expirations: Arc<AtomicU64>,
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
    /// Valid packets received.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::SeqCst)
    }
    /// Times a command expired and the motor was disabled.
    pub fn expirations(&self) -> u64 {
        self.expirations.load(Ordering::SeqCst)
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

/// Start a board simulator thread serving `plant` (its time starts at the first packet).
pub fn spawn_board<P: Exoskeleton + Send + 'static>(
    mut plant: P,
    config: BoardConfig,
) -> Result<BoardHandle, PlantError> {
    let addr_text = config.bind.to_string();
    if !config.bind.ip().is_loopback() {
        return Err(PlantError::BadDevice {
            device: addr_text,
            message: "the board simulator binds loopback only".into(),
        });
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
    let received = Arc::new(AtomicU64::new(0));
    let expirations = Arc::new(AtomicU64::new(0));
    let (stop2, faults2, received2, expirations2) = (
        stop.clone(),
        faults.clone(),
        received.clone(),
        expirations.clone(),
    );
    let timeout = Duration::from_millis(config.command_timeout_ms);
    let thread = std::thread::Builder::new()
        .name("board-sim".into())
        .spawn(move || {
            let mut origin: Option<Instant> = None;
            let mut last_command: Option<Instant> = None;
            let mut expired = false;
            let mut seq = 0u32;
            let mut buf = [0u8; 64];
            while !stop2.load(Ordering::SeqCst) {
                let got = socket.recv_from(&mut buf);
                let now = Instant::now();
                if let Some(at) = last_command
                    && !expired
                    && now.duration_since(at) > timeout
                {
                    expired = true;
                    expirations2.fetch_add(1, Ordering::SeqCst);
                    let t = origin.map_or(0.0, |o| now.duration_since(o).as_secs_f64());
                    let _ = plant.command(Command::Disable, t);
                }
                let Ok((n, from)) = got else { continue };
                let Ok(packet) = wire::decode(&buf[..n]) else {
                    continue;
                };
                received2.fetch_add(1, Ordering::SeqCst);
                let origin = *origin.get_or_insert(now);
                let t = now.duration_since(origin).as_secs_f64();
                let echo = match packet {
                    Packet::Command { seq, command } => {
                        last_command = Some(now);
                        expired = false;
                        let _ = plant.command(command, t);
                        seq
                    }
                    Packet::Heartbeat { seq } => seq,
                    Packet::State { .. } => continue,
                };
                if faults2.silent.load(Ordering::SeqCst) {
                    continue;
                }
                let Ok(sensors) = plant.read(t) else { continue };
                seq = seq.wrapping_add(1);
                let mut out = [0u8; wire::MAX_LEN];
                let len = wire::encode(
                    &Packet::State {
                        seq,
                        echo,
                        sensors,
                        expired,
                    },
                    &mut out,
                );
                if faults2.corrupt_crc.load(Ordering::SeqCst) {
                    out[len - 1] ^= 0xFF;
                }
                let _ = socket.send_to(&out[..len], from);
            }
        })
        .map_err(io)?;
    Ok(BoardHandle {
        addr,
        stop,
        faults,
        received,
        expirations,
        thread: Some(thread),
    })
}
