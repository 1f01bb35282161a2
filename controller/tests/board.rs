//! The board simulator against a bad sender on loopback: replays, a second socket, non-finite
//! values. Raw sockets stand in for the host so a test can send exactly what an attacker or a
//! broken network would.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use gazegate_controller::wire::{self, Packet};
use gazegate_controller::{
    BoardConfig, BoardHandle, Command, DriveLimits, HumanParams, SimPlant, StoopTask, UserProfile,
    spawn_board,
};

fn board(config: BoardConfig) -> BoardHandle {
    let plant = SimPlant::new(
        &UserProfile::default(),
        Default::default(),
        HumanParams::default(),
        StoopTask::default(),
    );
    spawn_board(plant, config).expect("board binds 127.0.0.1:0")
}

/// A raw sender with its own socket (so its own address).
struct Sender(UdpSocket);

impl Sender {
    fn to(board: SocketAddr) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.connect(board).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        Self(socket)
    }

    fn bytes(packet: &Packet) -> Vec<u8> {
        let mut buf = [0u8; wire::MAX_LEN];
        let n = wire::encode(packet, &mut buf);
        buf[..n].to_vec()
    }

    fn send(&self, packet: &Packet) {
        self.0.send(&Self::bytes(packet)).unwrap();
    }

    fn command(&self, seq: u32, command: Command) {
        self.send(&Packet::Command { seq, command });
    }

    /// A heartbeat and the State that echoes it, or `None` when none comes within 50 ms.
    fn state(&self, seq: u32) -> Option<(gazegate_controller::Sensors, bool)> {
        self.send(&Packet::Heartbeat { seq });
        let mut buf = [0u8; 64];
        let deadline = Instant::now() + Duration::from_millis(50);
        while Instant::now() < deadline {
            let Ok(n) = self.0.recv(&mut buf) else {
                return None;
            };
            if let Ok(Packet::State {
                echo,
                sensors,
                expired,
                ..
            }) = wire::decode(&buf[..n])
                && echo == seq
            {
                return Some((sensors, expired));
            }
        }
        None
    }
}

#[test]
fn a_replayed_command_does_not_rearm_the_expiry() {
    let board = board(BoardConfig::default());
    let host = Sender::to(board.addr());
    let fresh = Sender::bytes(&Packet::Command {
        seq: 1,
        command: Command::Torque { tau_nm: 50.0 },
    });
    host.0.send(&fresh).unwrap();
    let sent = Instant::now();
    let mut seq = 1;
    let mut expired_after = None;
    // Replay the captured datagram every 5 ms for 0.4 s, probing the state with fresh heartbeats.
    while sent.elapsed() < Duration::from_millis(400) && expired_after.is_none() {
        host.0.send(&fresh).unwrap();
        seq += 1;
        if let Some((_, true)) = host.state(seq) {
            expired_after = Some(sent.elapsed());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let after = expired_after.expect("the motor was disabled despite the replays");
    // command_timeout_ms = 100 after the one fresh command (plus a busy machine's slack).
    assert!(
        after >= Duration::from_millis(100) && after < Duration::from_millis(350),
        "{after:?}"
    );
    assert_eq!(board.expirations(), 1);
    assert!(board.refusals().stale >= 5, "{:?}", board.refusals());
}

#[test]
fn a_datagram_from_a_second_socket_is_refused() {
    let board = board(BoardConfig::default());
    let host = Sender::to(board.addr());
    assert!(host.state(1).is_some(), "the first sender becomes the host");
    let intruder = Sender::to(board.addr());
    intruder.command(1000, Command::Torque { tau_nm: 50.0 });
    assert!(
        intruder.state(1001).is_none(),
        "no answer to a foreign sender"
    );
    assert_eq!(board.refusals().foreign, 2);
    std::thread::sleep(Duration::from_millis(150));
    let (sensors, _) = host.state(2).expect("the host is still served");
    // 50 N m would draw 50 / 4.5 = 11 A; an applied command would also have expired by now.
    assert!(sensors.current_a.abs() < 1e-3, "{sensors:?}");
    assert_eq!(
        board.expirations(),
        0,
        "the foreign command was never applied"
    );
}

#[test]
fn non_finite_commands_are_refused_and_the_physics_stays_finite() {
    let board = board(BoardConfig::default());
    let host = Sender::to(board.addr());
    let bad = [
        Command::Torque { tau_nm: f64::NAN },
        Command::Torque {
            tau_nm: f64::INFINITY,
        },
        Command::Torque {
            tau_nm: f64::NEG_INFINITY,
        },
        Command::Position {
            theta_rad: 0.3,
            omega_rad_s: f64::NAN,
        },
    ];
    let mut seq = 0;
    for command in bad {
        seq += 1;
        host.command(seq, command);
        std::thread::sleep(Duration::from_millis(5));
        seq += 1;
        let (s, expired) = host.state(seq).expect("the board answers the heartbeat");
        assert!(
            s.theta_rad.is_finite() && s.omega_rad_s.is_finite() && s.current_a.is_finite(),
            "{command:?} reached the physics: {s:?}"
        );
        assert!(!expired, "no command was ever accepted, so none expired");
    }
    assert_eq!(board.refusals().not_finite, 4);
}

#[test]
fn a_silent_host_is_released_and_the_next_sender_connects() {
    let board = board(BoardConfig {
        host_release_ms: 150,
        drive: DriveLimits {
            command_timeout_ms: 50,
            ..DriveLimits::default()
        },
        ..BoardConfig::default()
    });
    let (first, second) = (Sender::to(board.addr()), Sender::to(board.addr()));
    assert!(first.state(7).is_some());
    assert!(second.state(1).is_none());
    std::thread::sleep(Duration::from_millis(250));
    assert!(
        second.state(1).is_some(),
        "a restarted controller reconnects"
    );
    assert!(first.state(8).is_none(), "and the old one is now foreign");
    assert!(
        spawn_board(
            SimPlant::new(
                &UserProfile::default(),
                Default::default(),
                HumanParams::default(),
                StoopTask::default(),
            ),
            BoardConfig {
                host_release_ms: 100,
                ..BoardConfig::default()
            },
        )
        .unwrap_err()
        .to_string()
        .contains("host_release_ms"),
        "a release shorter than the expiry is refused"
    );
}

/// The torque the board's motor makes from a State's current (k_t N eta i).
fn motor_nm(s: &gazegate_controller::Sensors) -> f64 {
    gazegate_controller::MotorParams::default().nm_per_a() * s.current_a
}

#[test]
fn a_torque_command_beyond_the_boards_limit_is_clamped_to_it() {
    let board = board(BoardConfig::default());
    let limit = DriveLimits::default().max_torque_nm;
    let host = Sender::to(board.addr());
    let (mut seq, mut peak) = (0, 0.0f64);
    let start = Instant::now();
    // Torque 1000 every 5 ms for 0.2 s (the rate limit reaches 60 N m in 60 ms).
    while start.elapsed() < Duration::from_millis(200) {
        seq += 1;
        host.command(seq, Command::Torque { tau_nm: 1000.0 });
        seq += 1;
        if let Some((s, _)) = host.state(seq) {
            peak = peak.max(motor_nm(&s).abs());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Before the board had limits of its own this drew the drive's 30 A (135 N m).
    // (The State carries the current as f32.)
    assert!(
        (peak - limit).abs() < 1e-4,
        "peak {peak} N m, board limit {limit}"
    );
}

#[test]
fn a_step_in_one_packet_reaches_the_motor_at_the_boards_rate() {
    let board = board(BoardConfig::default());
    let rate = DriveLimits::default().max_torque_rate_nm_per_s;
    let host = Sender::to(board.addr());
    assert!(host.state(1).is_some());
    let sent = Instant::now();
    host.command(2, Command::Torque { tau_nm: -50.0 });
    let mut seq = 2;
    let mut last = 0.0;
    while sent.elapsed() < Duration::from_millis(90) {
        seq += 1;
        let Some((s, _)) = host.state(seq) else {
            continue;
        };
        // What the motor makes can only be what the rate allows since the command left.
        let tau = motor_nm(&s);
        let allowed = rate * sent.elapsed().as_secs_f64();
        assert!(
            tau.abs() <= allowed + 1e-4,
            "{tau} N m after {:?}",
            sent.elapsed()
        );
        last = tau;
        // Keep the command fresh.
        seq += 1;
        host.command(seq, Command::Torque { tau_nm: -50.0 });
    }
    assert!(last < -20.0, "the torque ramped towards -50 N m: {last}");
}

#[test]
fn no_command_for_the_timeout_means_zero_torque() {
    let board = board(BoardConfig::default());
    let host = Sender::to(board.addr());
    host.command(1, Command::Torque { tau_nm: -20.0 });
    std::thread::sleep(Duration::from_millis(40));
    let (s, expired) = host.state(2).expect("answered");
    assert!(!expired && motor_nm(&s) < -10.0, "{s:?}");
    // Heartbeats only from now on: 100 ms after the command the motor is off.
    let mut seq = 2;
    let sent = Instant::now();
    let off_after = loop {
        seq += 1;
        if let Some((s, true)) = host.state(seq) {
            assert_eq!(s.current_a, 0.0, "zero torque once expired: {s:?}");
            break sent.elapsed();
        }
        assert!(sent.elapsed() < Duration::from_secs(2), "never expired");
        std::thread::sleep(Duration::from_millis(5));
    };
    // 100 ms after the command, 40 of them already slept (plus a busy machine's slack).
    assert!(off_after < Duration::from_millis(400), "{off_after:?}");
    assert_eq!(board.expirations(), 1);
}
