//! Real time under load (issue 35), on a real server on loopback: a session whose detector is
//! slower than its frames drops the frames it can no longer answer in time and answers the
//! newest, the same way on HTTP, WebSocket and gRPC; a frame older than `max_frame_age_ms`
//! when inference would start is dropped; the controller's box term follows only fresh
//! decisions, and a decision about an old frame is ignored however fresh its arrival. The
//! frame-rate paths run with the CPU loaded by spinning threads too.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use gazegate_api::v1;
use gazegate_controller::{
    AuditTick, GateClient, GateClientConfig, GateSource, GateView, GateWatchdog, GlassesClock,
    SafetyState, SharedGate, SimSetup, audit_evidence,
};
use gazegate_report::bench::CpuLoad;
use tokio_tungstenite::tungstenite::Message;

use crate::server::support::*;

/// The frame period of the glasses here: 25 fps.
const PERIOD: Duration = Duration::from_millis(40);

/// A follower of session `id` on the clock of `t0`, mapping the glasses' clock `how`, keeping
/// what it hears.
fn follower(url: &str, id: &str, t0: Instant, how: GlassesClock) -> (GateClient, SharedGate) {
    let (publisher, gate) = SharedGate::new();
    let config = GateClientConfig {
        backoff_min_s: 0.05,
        glasses_clock: how,
        ..GateClientConfig::new(url.to_string(), id.to_string())
    };
    let now = move || t0.elapsed().as_secs_f64();
    let client = GateClient::spawn_recording(config, publisher, now, 100_000).unwrap();
    (client, gate)
}

fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "timed out: {what}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The value of a `/metrics` counter line, 0 when absent.
fn counter(metrics: &str, line_start: &str) -> f64 {
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(line_start)?.trim().parse().ok())
        .unwrap_or(0.0)
}

/// One run of the loop against a session whose detector takes 2.5 frame periods: frames at
/// 25 fps while the wearer bends and lifts, then none. What the test checks comes back.
struct Behind {
    sent: usize,
    /// Decisions and when each came back (the glasses' side, t0's clock).
    decisions: Vec<(v1::FrameDecision, f64)>,
    /// Answers saying a frame was dropped.
    dropped: usize,
    audit: gazegate_controller::EvidenceAudit,
    /// (t, alpha_b, safety normal) of every tick.
    ticks: Vec<(f64, f64, bool)>,
    last_capture_s: f64,
    metrics: String,
}

fn run_behind(how: GlassesClock) -> Behind {
    let rt = runtime();
    let per_run = PERIOD * 5 / 2;
    let server = start_slowed(&rt, test_config(), per_run);
    let (png, _, on, _) = scene(server.http_addr());
    let grpc = format!("http://{}", server.grpc_addr());
    let (mut client, id) = grpc_session(&rt, &grpc);
    let setup = SimSetup::default();
    let max_age = setup.params.safety.gate_max_age_s;
    let t0 = Instant::now();
    let (follow, gate) = follower(&grpc, &id, t0, how);

    let control = wearer_bending(setup, gate, t0, 5.0);

    // 2 s of frames on the grasped box at 25 fps, stamped at capture on t0's clock; the
    // answers are read as they come, apart from the sending.
    let gaze = (on.0 / f64::from(SCENE_W), on.1 / f64::from(SCENE_H));
    let sent = 50;
    let (decisions, last_capture_s) = rt.block_on(async {
        let (tx, mut out) = frame_call(&mut client, open_stream(&id)).await;
        let reader = tokio::spawn(async move {
            let mut v = Vec::new();
            while let Some(d) = out.message().await.unwrap() {
                v.push((d, t0.elapsed().as_secs_f64()));
            }
            v
        });
        let mut tick = tokio::time::interval(PERIOD);
        let mut last = 0.0;
        for _ in 0..sent {
            tick.tick().await;
            last = t0.elapsed().as_secs_f64();
            tx.send(frame_request(last, &png, Some(gaze)))
                .await
                .unwrap();
        }
        drop(tx);
        (reader.await.unwrap(), last)
    });
    let (answers, dropped): (Vec<_>, Vec<_>) = decisions
        .into_iter()
        .partition(|(d, _)| d.dropped() == v1::DropReason::None);
    assert!(
        dropped
            .iter()
            .all(|(d, _)| d.gate() == v1::GateLevel::Unspecified && d.detections.is_empty()),
        "a dropped frame's answer is no decision"
    );
    let (decisions, dropped) = (answers, dropped.len());
    let (seen, _) = control.join().unwrap();
    let ticks: Vec<AuditTick> = seen
        .iter()
        .map(|(t, _)| AuditTick {
            t_s: t.t_s,
            alpha_b: t.alpha_b,
            gate: t.gate,
        })
        .collect();
    let normal = seen.iter().map(|(_, s)| matches!(s, SafetyState::Normal));
    let heard = follow.heard();
    follow.stop();
    let audit = audit_evidence(&ticks, &heard, 0.0, max_age, 0.001);
    let metrics =
        String::from_utf8(http(server.http_addr(), "GET", "/metrics", None, b"").body).unwrap();
    rt.block_on(server.shutdown());
    Behind {
        sent,
        decisions,
        dropped,
        audit,
        ticks: ticks
            .iter()
            .zip(normal)
            .map(|(t, n)| (t.t_s, t.alpha_b, n))
            .collect(),
        last_capture_s,
        metrics,
    }
}

/// What every run of [`run_behind`] must show.
fn check_behind(b: &Behind, how: &str) {
    let max_age = SimSetup::default().params.safety.gate_max_age_s;
    let answered = b.decisions.len();
    // Frames were dropped: 2 s of frames take 5 s to answer one by one.
    assert!(
        answered < b.sent * 3 / 4 && answered >= 8,
        "{how}: {answered} of {} answered",
        b.sent
    );
    assert_eq!(
        answered + b.dropped,
        b.sent,
        "{how}: every frame answered, as dropped or not"
    );
    let last = &b.decisions.last().unwrap().0;
    assert_eq!(
        (last.frame_index, last.frames_dropped),
        ((b.sent - 1) as u64, (b.sent - answered) as u64),
        "{how}: the newest frame is answered last, the rest counted as dropped"
    );
    assert!(
        counter(
            &b.metrics,
            "gazegate_frames_dropped_total{reason=\"overtaken\"}"
        ) >= (b.sent - answered) as f64,
        "{how}: {}",
        b.metrics
    );
    // The newest was answered: no answer more than a wait and a run behind its capture, where
    // one by one the last would come 3 s late.
    for (d, at) in &b.decisions {
        let age = at - d.timestamp_s;
        assert!(
            age < 0.45,
            "{how}: frame {} answered {age:.3} s after its capture",
            d.frame_index
        );
    }
    let ages = b.audit.age_at_arrival.unwrap();
    assert!(ages.max_s < 0.45, "{how}: {ages:?}");
    // The box term followed the fresh decisions while they came...
    assert!(
        b.ticks
            .iter()
            .any(|&(t, alpha_b, _)| t < b.last_capture_s && alpha_b == 1.0),
        "{how}: the box term never came on"
    );
    // ...never ran on evidence older than the bound (to within what the clock map is short
    // by: nothing with a shared clock, the fastest decision's transits with an estimated one,
    // plus a tick)...
    let allowance = b.audit.estimate_error_s.unwrap().max(0.0) + 0.002;
    let allowed = if how == "shared" { 0.0 } else { allowance };
    assert!(
        b.audit.stale_box_s <= allowed,
        "{how}: the box term ran {:.4} s on stale evidence: {:?}",
        b.audit.stale_box_s,
        b.audit
    );
    // ...and went once the last frame's decision was too old.
    let off_by = b.last_capture_s + max_age + 0.1;
    let late = b
        .ticks
        .iter()
        .find(|&&(t, alpha_b, _)| t > off_by && alpha_b != 0.0);
    assert!(late.is_none(), "{how}: box term on at {late:?}");
    assert!(
        b.ticks.iter().all(|t| t.2),
        "{how}: a fallback, not a fault"
    );
}

#[test]
fn a_session_behind_its_frames_answers_the_newest_and_the_box_term_follows_only_fresh_decisions() {
    // Quiet with the recording's clock shared; then with both cores loaded by spinning threads,
    // the glasses' clock estimated from the stream as a deployment does.
    let quiet = run_behind(GlassesClock::Shared { offset_s: 0.0 });
    check_behind(&quiet, "shared");
    let loaded = {
        let _load = CpuLoad::start(2);
        run_behind(GlassesClock::default())
    };
    check_behind(&loaded, "estimated, loaded");
}

#[test]
fn a_decision_about_an_old_frame_is_ignored_though_it_arrives_now() {
    let rt = runtime();
    let server = start(&rt, test_config());
    let (png, _, on, _) = scene(server.http_addr());
    let grpc = format!("http://{}", server.grpc_addr());
    let gaze = (on.0 / f64::from(SCENE_W), on.1 / f64::from(SCENE_H));
    let max_age_s = SimSetup::default().params.safety.gate_max_age_s;
    let watchdog = GateWatchdog::new(max_age_s);
    for how in [
        GlassesClock::Shared { offset_s: 0.0 },
        GlassesClock::default(),
    ] {
        let (mut client, id) = grpc_session(&rt, &grpc);
        let t0 = Instant::now();
        let (follow, mut gate) = follower(&grpc, &id, t0, how);
        wait_until("the subscription", || {
            follow.stats().connects.load(Ordering::Relaxed) > 0
        });
        let now = || t0.elapsed().as_secs_f64();
        let heard = |n: u64| follow.stats().decisions.load(Ordering::Relaxed) >= n;
        // A fresh frame, stamped as it is sent, answered On, and the controller's view of it once
        // the follower has it: On while the decision is younger than the watchdog's bound. Under
        // load (the whole suite on two cores) a round trip can take longer than that, and then
        // the view must read unavailable and the next frame is tried, at most 20 in all.
        let take_fresh = |client: &mut _, gate: &mut SharedGate, decisions: &mut u64| {
            for _ in 0..20 {
                let requests = vec![open_stream(&id), frame_request(now(), &png, Some(gaze))];
                let d = stream_decisions(&rt, client, requests);
                assert_eq!(d.last().unwrap().gate(), v1::GateLevel::On, "{how:?}");
                *decisions += 1;
                wait_until("the fresh decision", || heard(*decisions));
                let t = now();
                let s = gate.sample(t);
                let age = t - s.latest.unwrap().at_s;
                if age <= max_age_s {
                    assert_eq!(watchdog.view(&s, t), GateView::On, "{how:?}: {age} s old");
                    return;
                }
                assert_eq!(
                    watchdog.view(&s, t),
                    GateView::Unavailable,
                    "{how:?}: {age} s old"
                );
            }
            panic!("{how:?}: no fresh decision came back within the watchdog's bound in 20 tries");
        };
        // Fresh frames: the gate goes on and the controller takes it.
        let mut decisions = 0u64;
        for _ in 0..3 {
            let requests = vec![open_stream(&id), frame_request(now(), &png, Some(gaze))];
            stream_decisions(&rt, &mut client, requests);
            decisions += 1;
        }
        take_fresh(&mut client, &mut gate, &mut decisions);
        // Frames captured a second ago, answered On now: the controller does not take them.
        let mut requests = vec![open_stream(&id)];
        requests.extend(
            (0..3).map(|k| frame_request(now() - 1.0 + 0.01 * f64::from(k), &png, Some(gaze))),
        );
        let old = stream_decisions(&rt, &mut client, requests);
        assert!(old.iter().all(|d| d.gate() == v1::GateLevel::On), "{how:?}");
        decisions += 3;
        wait_until("the old decisions", || heard(decisions));
        let t = now();
        let s = gate.sample(t);
        let held = s.latest.unwrap();
        assert!(
            t - held.at_s > 0.9,
            "{how:?}: dated by its capture: {s:?} at {t}"
        );
        assert_eq!(watchdog.view(&s, t), GateView::Unavailable, "{how:?}");
        // A fresh one counts again.
        take_fresh(&mut client, &mut gate, &mut decisions);
        follow.stop();
    }
    rt.block_on(server.shutdown());
}

/// A session over HTTP on a server whose detector takes `per_run`.
fn slow_http_server(
    rt: &tokio::runtime::Runtime,
    per_run: Duration,
    max_frame_age_ms: Option<f64>,
) -> (gazegate_server::Server, String) {
    let mut config = test_config();
    config.max_frame_age_ms = max_frame_age_ms;
    let server = start_slowed(rt, config, per_run);
    let id = http_session(server.http_addr(), "{}");
    (server, id)
}

/// `n` frames posted to session `id` 50 ms apart, each stamped on t0's clock as it goes: the
/// answers, in sending order.
fn staggered_posts(addr: SocketAddr, id: &str, png: &[u8], n: u32, t0: Instant) -> Vec<Reply> {
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..n)
            .map(|k| {
                s.spawn(move || {
                    std::thread::sleep(Duration::from_millis(50) * k);
                    let t = t0.elapsed().as_secs_f64();
                    let path = format!("/v1/sessions/{id}/frames?timestamp_s={t}");
                    http(addr, "POST", &path, Some("image/png"), png)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

#[test]
fn http_websocket_and_grpc_drop_a_busy_sessions_overtaken_frames_alike() {
    let rt = runtime();
    let per_run = Duration::from_millis(300);
    let (server, id) = slow_http_server(&rt, per_run, None);
    let addr = server.http_addr();
    let png = frame_png(1, SCENE_W, SCENE_H);
    let t0 = Instant::now();
    let _load = CpuLoad::start(2);

    // HTTP: five posts 50 ms apart while the first runs: the first and the newest are answered,
    // the three between are dropped with a JSON 409 naming why.
    let replies = staggered_posts(addr, &id, &png, 5, t0);
    let statuses: Vec<u16> = replies.iter().map(|r| r.status).collect();
    assert_eq!(statuses, [200, 409, 409, 409, 200]);
    for r in &replies[1..4] {
        let e = r.json();
        assert_eq!(e["error"], "frame_dropped", "{e}");
        assert!(
            e["message"].as_str().unwrap().contains("newer frame"),
            "{e}"
        );
    }
    let newest = replies[4].json();
    assert_eq!(
        (
            newest["frame_index"].as_u64(),
            newest["frames_dropped"].as_u64()
        ),
        (Some(4), Some(3)),
        "{newest}"
    );
    let info = http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"").json();
    assert_eq!(
        (info["frames"].as_u64(), info["frames_dropped"].as_u64()),
        (Some(2), Some(3)),
        "{info}"
    );

    // WebSocket: a frame, and while it runs four back to back: decisions for the first and the
    // newest only. (Sent all at once, the first would be overtaken too: it is only safe from
    // that once its turn has come.)
    let ws_session = http_session(addr, "{}");
    let ws_decisions = rt.block_on(async {
        let url = format!("ws://{addr}/v1/sessions/{ws_session}/stream");
        let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        for k in 0..5 {
            let header = serde_json::json!({"type": "frame", "timestamp_s": f64::from(k) * 0.04});
            ws.send(Message::Text(header.to_string().into()))
                .await
                .unwrap();
            ws.send(Message::Binary(png.clone().into())).await.unwrap();
            if k == 0 {
                tokio::time::sleep(per_run / 3).await;
            }
        }
        let mut v = Vec::new();
        for _ in 0..5 {
            let msg = tokio::time::timeout(Duration::from_secs(20), ws.next())
                .await
                .unwrap()
                .unwrap()
                .unwrap();
            let Message::Text(text) = msg else {
                panic!("{msg:?}")
            };
            v.push(serde_json::from_str::<serde_json::Value>(text.as_str()).unwrap());
        }
        v
    });
    // One answer per frame, in order: the dropped ones as HTTP's 409 body, naming the frame.
    for (k, e) in ws_decisions[1..4].iter().enumerate() {
        assert_eq!(e["error"], "frame_dropped", "{e}");
        assert!(
            e["message"]
                .as_str()
                .unwrap()
                .contains(&format!("frame {}", k + 1)),
            "{e}"
        );
    }
    let indices: Vec<_> = [&ws_decisions[0], &ws_decisions[4]]
        .iter()
        .map(|d| (d["frame_index"].as_u64(), d["frames_dropped"].as_u64()))
        .collect();
    assert_eq!(indices, [(Some(0), Some(0)), (Some(4), Some(3))]);

    // gRPC: the same five frames in one StreamFrames call.
    let grpc = format!("http://{}", server.grpc_addr());
    let (mut client, grpc_session_id) = grpc_session(&rt, &grpc);
    let decisions = rt.block_on(async {
        let (tx, mut out) = frame_call(&mut client, open_stream(&grpc_session_id)).await;
        for k in 0..5 {
            tx.send(frame_request(f64::from(k) * 0.04, &png, None))
                .await
                .unwrap();
            if k == 0 {
                tokio::time::sleep(per_run / 3).await;
            }
        }
        drop(tx);
        let mut v = Vec::new();
        while let Some(d) = out.message().await.unwrap() {
            v.push((d.frame_index, d.frames_dropped, d.dropped()));
        }
        v
    });
    use v1::DropReason::{None as Decided, Overtaken};
    assert_eq!(
        decisions,
        [
            (0, 0, Decided),
            (1, 1, Overtaken),
            (2, 2, Overtaken),
            (3, 3, Overtaken),
            (4, 3, Decided)
        ]
    );
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    assert_eq!(
        counter(
            &metrics,
            "gazegate_frames_dropped_total{reason=\"overtaken\"}"
        ),
        9.0,
        "{metrics}"
    );
    rt.block_on(server.shutdown());
}

#[test]
fn a_frame_too_old_when_inference_would_start_is_dropped_and_the_bound_is_checked() {
    let rt = runtime();
    // A run takes 300 ms, a frame may start at most 150 ms after its capture: a frame that waits
    // behind a run is too old by its turn, though nothing newer overtook it.
    let (server, id) = slow_http_server(&rt, Duration::from_millis(300), Some(150.0));
    let addr = server.http_addr();
    let png = frame_png(1, SCENE_W, SCENE_H);
    let t0 = Instant::now();
    let replies = staggered_posts(addr, &id, &png, 2, t0);
    assert_eq!(replies[0].status, 200);
    assert_eq!(replies[1].status, 409);
    let e = replies[1].json();
    assert!(
        e["message"]
            .as_str()
            .unwrap()
            .contains("max_frame_age_ms = 150"),
        "{e}"
    );
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    assert_eq!(
        counter(
            &metrics,
            "gazegate_frames_dropped_total{reason=\"too_old\"}"
        ),
        1.0,
        "{metrics}"
    );
    // A frame on its own is answered: the bound counts from capture, not from the session's start.
    std::thread::sleep(Duration::from_millis(400));
    let t = t0.elapsed().as_secs_f64();
    let r = http(
        addr,
        "POST",
        &format!("/v1/sessions/{id}/frames?timestamp_s={t}"),
        Some("image/png"),
        &png,
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    rt.block_on(server.shutdown());

    // The bound is range-checked, naming itself.
    for bad in [0.0, -1.0, f64::NAN, 1e9] {
        let mut config = test_config();
        config.max_frame_age_ms = Some(bad);
        let e = config.validate().unwrap_err().to_string();
        assert!(e.contains("max_frame_age_ms"), "{bad}: {e}");
    }
}
