//! The gaze-gate service under hostile input, slow clients and faults (issue 19, docs/hardening.md
//! "Hardening"): each test provokes the attack or fault on a real server on 127.0.0.1 and checks
//! the answer. The real ONNX Runtime detector serves everything but the panic test, whose
//! detector panics on purpose (the scheduler's containment is what it tests).

use std::io::{Cursor, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use gazegate_api::v1;
use gazegate_server::{Detect, Detection, ModelMeta, Server, ServerConfig};
use tokio_tungstenite::tungstenite::Message;

use crate::server::support::*;

/// A PNG that declares `width` x `height` 8-bit RGB pixels but carries only its first `rows`
/// rows, all black, deflated: a few tens of KB whose decoding would allocate width * height * 3
/// bytes before finding that the data ends.
fn png_bomb(width: u32, height: u32, rows: usize) -> Vec<u8> {
    fn chunk(png: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        let mut crc = flate2::Crc::new();
        crc.update(kind);
        crc.update(data);
        png.extend((data.len() as u32).to_be_bytes());
        png.extend(kind);
        png.extend(data);
        png.extend(crc.sum().to_be_bytes());
    }
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = [width.to_be_bytes(), height.to_be_bytes()].concat();
    ihdr.extend([8, 2, 0, 0, 0]); // 8 bits, RGB, deflate, adaptive filtering, not interlaced
    chunk(&mut png, b"IHDR", &ihdr);
    let row = vec![0u8; 1 + 3 * width as usize]; // filter type 0, then the pixels
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    for _ in 0..rows {
        z.write_all(&row).unwrap();
    }
    chunk(&mut png, b"IDAT", &z.finish().unwrap());
    chunk(&mut png, b"IEND", &[]);
    png
}

/// `VmRSS` and `VmHWM` (peak resident) of this process, bytes. nextest runs each test in its own
/// process, and the server runs inside it.
fn memory() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let kb = |key: &str| -> u64 {
        let line = status
            .lines()
            .find(|l| l.starts_with(key))
            .unwrap_or_else(|| panic!("{key} in /proc/self/status"));
        line.split_whitespace()
            .nth(1)
            .unwrap()
            .parse::<u64>()
            .unwrap()
            * 1024
    };
    (kb("VmRSS:"), kb("VmHWM:"))
}

#[test]
fn a_decompression_bomb_is_refused_from_its_header_on_every_transport_and_memory_stays_flat() {
    let bomb = png_bomb(23_000, 23_000, 960);
    assert!(
        (30_000..100_000).contains(&bomb.len()),
        "a ~65 KB bomb: {} bytes",
        bomb.len()
    );
    let declared = image::ImageReader::new(Cursor::new(&bomb))
        .with_guessed_format()
        .unwrap()
        .into_dimensions()
        .unwrap();
    assert_eq!(
        declared,
        (23_000, 23_000),
        "a well-formed header declaring 1.6 GB of RGB"
    );

    let rt = runtime();
    let server = start(&rt, test_config());
    let addr = server.http_addr();
    let id = http_session(addr, "{}");
    let (rss_before, peak_before) = memory();

    // Eight at once over HTTP, half of them as session frames.
    let replies: Vec<Reply> = std::thread::scope(|s| {
        let frames = format!("/v1/sessions/{id}/frames?timestamp_s=0");
        let handles: Vec<_> = (0..8)
            .map(|i| {
                let path = if i % 2 == 0 {
                    "/v1/detect".to_string()
                } else {
                    frames.clone()
                };
                let bomb = &bomb;
                s.spawn(move || http(addr, "POST", &path, Some("image/png"), bomb))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for r in &replies {
        let v = r.json();
        assert_eq!(
            (r.status, v["error"].as_str()),
            (413, Some("image_too_large")),
            "{v}"
        );
        let message = v["message"].as_str().unwrap();
        assert!(
            message.contains("23000 x 23000") && message.contains("max_image_pixels"),
            "{message}"
        );
    }

    // WebSocket and gRPC: the same refusal.
    rt.block_on(async {
        let (mut ws, _) =
            tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/{id}/stream"))
                .await
                .unwrap();
        ws.send(Message::Text(
            r#"{"type":"frame","timestamp_s":0.0}"#.into(),
        ))
        .await
        .unwrap();
        ws.send(Message::Binary(bomb.clone().into())).await.unwrap();
        let msg = tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .expect("an answer in time")
            .unwrap()
            .unwrap();
        let v: serde_json::Value = serde_json::from_str(msg.to_text().unwrap()).unwrap();
        assert_eq!(v["error"], "image_too_large", "{v}");
        assert!(
            v["message"].as_str().unwrap().contains("23000 x 23000"),
            "{v}"
        );
    });
    let url = format!("http://{}", server.grpc_addr());
    let (mut client, gid) = grpc_session(&rt, &url);
    let detect = rt
        .block_on(client.detect(v1::DetectRequest {
            image: bomb.clone(),
        }))
        .unwrap_err();
    assert!(
        detect.code() == tonic::Code::InvalidArgument
            && detect.message().contains("image_too_large"),
        "{detect:?}"
    );
    let e = rt.block_on(async {
        let mut out = client
            .stream_frames(tokio_stream::iter([
                open_stream(&gid),
                frame_request(0.0, &bomb, None),
            ]))
            .await
            .unwrap()
            .into_inner();
        out.message().await.unwrap_err()
    });
    assert!(
        e.code() == tonic::Code::InvalidArgument && e.message().contains("23000 x 23000"),
        "{e:?}"
    );

    // One decoded bomb alone would have added 1.6 GB at its peak.
    let (rss_after, peak_after) = memory();
    let mb = |b: u64| b as f64 / 1e6;
    assert!(
        peak_after < peak_before + 100_000_000,
        "peak resident memory grew from {:.0} to {:.0} MB",
        mb(peak_before),
        mb(peak_after)
    );
    assert!(
        rss_after < rss_before + 100_000_000,
        "resident memory grew from {:.0} to {:.0} MB",
        mb(rss_before),
        mb(rss_after)
    );
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    assert!(
        metrics.contains("gazegate_rejections_total{reason=\"image_too_large\"} 11"),
        "{metrics}"
    );
    // A normal frame still goes through.
    assert_eq!(
        http(
            addr,
            "POST",
            "/v1/detect",
            Some("image/png"),
            &frame_png(1, 64, 48)
        )
        .status,
        200
    );
    rt.block_on(server.shutdown());
}

/// Read until the server closes the socket (EOF or reset) or `limit` passes: whether it closed.
fn closed_within(s: &mut TcpStream, limit: Duration) -> bool {
    s.set_read_timeout(Some(limit)).unwrap();
    let mut buf = [0u8; 512];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return false;
            }
            Err(_) => return true,
        }
    }
}

#[test]
fn a_slow_loris_neither_stops_healthz_nor_keeps_its_sockets_past_the_header_timeout() {
    let rt = runtime();
    let mut config = test_config();
    config.http_limits.header_timeout_ms = 600;
    let server = start(&rt, config);
    let addr = server.http_addr();
    let sockets = 300;
    // Each client sends an endless header a byte every 50 ms, until the server closes on it.
    let loris: Vec<_> = (0..sockets)
        .map(|_| {
            rt.spawn(async move {
                use tokio::io::{AsyncReadExt, AsyncWriteExt};
                let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
                let header = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ";
                let started = Instant::now();
                let mut sent = 0usize;
                let mut buf = [0u8; 256];
                // Bounded: 5 s, far past the 0.6 s timeout.
                while started.elapsed() < Duration::from_secs(5) {
                    let byte = header.get(sent).copied().unwrap_or(b'a');
                    if s.write_all(&[byte]).await.is_err() {
                        return Some(sent);
                    }
                    sent += 1;
                    if let Ok(read) =
                        tokio::time::timeout(Duration::from_millis(50), s.read(&mut buf)).await
                    {
                        // EOF or reset: closed by the server; bytes would be an answer.
                        return match read {
                            Ok(0) | Err(_) => Some(sent),
                            Ok(_) => None,
                        };
                    }
                }
                None
            })
        })
        .collect();
    // Meanwhile /healthz answers, again and again.
    for _ in 0..10 {
        let r = http(addr, "GET", "/healthz", None, b"");
        assert_eq!((r.status, r.body.as_slice()), (200, b"ok\n".as_slice()));
        std::thread::sleep(Duration::from_millis(50));
    }
    let sent: Vec<Option<usize>> = rt
        .block_on(futures_util::future::join_all(loris))
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    let closed = sent.iter().flatten().count();
    assert_eq!(
        closed, sockets,
        "every slow-loris socket closed by the server: {sent:?}"
    );
    assert!(
        sent.iter().flatten().all(|&n| n >= 3),
        "each sent a few header bytes first: {sent:?}"
    );

    // A body sent too slowly: 408 naming the limit, instead of a handler waiting for ever.
    let mut config = test_config();
    config.http_limits.body_timeout_ms = 300;
    let slow_body = start(&rt, config);
    let mut s = TcpStream::connect(slow_body.http_addr()).unwrap();
    s.write_all(b"POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 1000\r\n\r\n\x89PNG").unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut answer = vec![0u8; 4096];
    let n = s.read(&mut answer).unwrap();
    let answer = String::from_utf8_lossy(&answer[..n]);
    assert!(
        answer.starts_with("HTTP/1.1 408")
            && answer.contains("body_timeout")
            && answer.contains("body_timeout_ms"),
        "{answer}"
    );
    rt.block_on(slow_body.shutdown());
    rt.block_on(server.shutdown());
}

#[test]
fn connections_past_the_cap_leave_the_probes_an_answer_and_refuse_the_rest() {
    let rt = runtime();
    let mut config = test_config();
    config.http_limits.max_connections = 4;
    config.http_limits.header_timeout_ms = 500;
    let server = start(&rt, config);
    let addr = server.http_addr();
    // Four idle connections fill the cap...
    let mut idle: Vec<TcpStream> = (0..4).map(|_| TcpStream::connect(addr).unwrap()).collect();
    // ...a probe is still answered, on one of the places kept past the cap (issue 37), and
    // anything else there is refused at once rather than queued.
    assert_eq!(http(addr, "GET", "/healthz", None, b"").status, 200);
    let other = http(addr, "GET", "/v1/models", None, b"");
    assert_eq!(
        (other.status, other.json()["error"].as_str()),
        (503, Some("connections_full"))
    );
    // The idle ones are closed by the header timeout, and the places are free again.
    for s in &mut idle {
        assert!(
            closed_within(s, Duration::from_secs(10)),
            "an idle connection outlived the header timeout"
        );
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while http(addr, "GET", "/v1/models", None, b"").status != 200 {
        assert!(
            Instant::now() < deadline,
            "the places came back within 10 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    rt.block_on(server.shutdown());
}

#[test]
fn an_idle_stream_frames_times_out_and_subscribers_are_capped_per_session() {
    let rt = runtime();
    let mut config = test_config();
    config.grpc_limits.first_message_timeout_ms = 300;
    config.sessions.max_subscribers = 2;
    let server = start(&rt, config);
    let url = format!("http://{}", server.grpc_addr());
    let (mut client, id) = grpc_session(&rt, &url);

    // A stream opened and never written to.
    let idle = rt.block_on(async {
        let never = futures_util::stream::pending::<v1::StreamFramesRequest>();
        tokio::time::timeout(Duration::from_secs(10), client.stream_frames(never))
            .await
            .expect("closed by the server")
    });
    let e = idle.unwrap_err();
    assert!(
        e.code() == tonic::Code::DeadlineExceeded
            && e.message().contains("first_message_timeout_ms"),
        "{e:?}"
    );

    // Two subscribers are allowed, the third is refused; when one leaves there is room again.
    let subscribe = |client: &mut gazegate_api::v1::gaze_gate_client::GazeGateClient<
        tonic::transport::Channel,
    >| {
        rt.block_on(client.subscribe_decisions(v1::SubscribeDecisionsRequest {
            session_id: id.clone(),
        }))
        .map(|r| r.into_inner())
    };
    let first = subscribe(&mut client).unwrap();
    let _second = subscribe(&mut client).unwrap();
    let third = subscribe(&mut client).unwrap_err();
    assert!(
        third.code() == tonic::Code::ResourceExhausted
            && third.message().contains("max_subscribers"),
        "{third:?}"
    );
    drop(first);
    // The server sees the subscriber gone at its next keep-alive (100 ms here).
    let again = (0..100).find_map(|_| {
        std::thread::sleep(Duration::from_millis(50));
        subscribe(&mut client).ok()
    });
    assert!(again.is_some(), "a freed place is taken again");
    rt.block_on(server.shutdown());
}

#[test]
fn a_gaze_flood_is_refused_with_the_count_and_the_cap() {
    let rt = runtime();
    let server = start(&rt, test_config());
    let addr = server.http_addr();
    let id = http_session(addr, "{}");
    let batch = |n: usize| {
        let samples: Vec<_> = (0..n)
            .map(|i| serde_json::json!({"timestamp_s": i as f64 / 256.0, "x": 0.5, "y": 0.5}))
            .collect();
        serde_json::json!({ "samples": samples }).to_string()
    };
    let path = format!("/v1/sessions/{id}/gaze");
    let r = http(
        addr,
        "POST",
        &path,
        Some("application/json"),
        batch(10_001).as_bytes(),
    );
    let v = r.json();
    assert_eq!(
        (r.status, v["error"].as_str()),
        (413, Some("too_many_samples")),
        "{v}"
    );
    assert!(
        v["message"].as_str().unwrap().contains("10001")
            && v["message"].as_str().unwrap().contains("10000"),
        "{v}"
    );
    let ok = http(
        addr,
        "POST",
        &path,
        Some("application/json"),
        batch(10_000).as_bytes(),
    );
    assert_eq!(
        (ok.status, ok.json()["accepted"].as_u64()),
        (200, Some(10_000))
    );
    // The buffer keeps its 2 s horizon: 513 samples at 256 Hz (binary-exact times).
    assert_eq!(ok.json()["buffered"], 513);

    let url = format!("http://{}", server.grpc_addr());
    let (mut client, gid) = grpc_session(&rt, &url);
    let samples = (0..10_001)
        .map(|i| v1::GazeSample {
            timestamp_s: i as f64 * 0.005,
            x: 0.5,
            y: 0.5,
            units: v1::GazeUnits::Normalized as i32,
        })
        .collect();
    let flood = v1::StreamFramesRequest {
        item: Some(v1::stream_frames_request::Item::Gaze(v1::GazeBatch {
            samples,
        })),
    };
    let e = rt.block_on(async {
        let mut out = client
            .stream_frames(tokio_stream::iter([open_stream(&gid), flood]))
            .await
            .unwrap()
            .into_inner();
        out.message().await.unwrap_err()
    });
    assert!(
        e.code() == tonic::Code::OutOfRange && e.message().contains("10001"),
        "{e:?}"
    );
    rt.block_on(server.shutdown());
}

/// A detector that panics on frames whose first pixel is pure red (as a bug in letterboxing or
/// in a model runtime would), and finds nothing elsewhere.
struct PanicsOnRed;

impl Detect for PanicsOnRed {
    fn meta(&self) -> ModelMeta {
        ModelMeta::square_named("panics-on-red", 64, ["box-grasped", "box-not-grasped"])
    }

    fn head(
        &mut self,
        _: &[f32],
        _: usize,
    ) -> Result<(Vec<f32>, gazegate_infer::HeadShape), gazegate_infer::Error> {
        unreachable!("the double answers whole frames (detect)")
    }

    fn detect(
        &mut self,
        images: &[image::RgbImage],
        _: &gazegate_server::PostprocessConfig,
    ) -> Result<Vec<Vec<Detection>>, gazegate_infer::Error> {
        if images.iter().any(|im| im.get_pixel(0, 0).0 == [255, 0, 0]) {
            panic!("a marked frame");
        }
        Ok(vec![vec![]; images.len()])
    }
}

fn png_of(color: [u8; 3]) -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbImage::from_pixel(32, 24, image::Rgb(color))
        .write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

#[test]
fn a_panicking_frame_gets_500_and_every_instance_lives() {
    let rt = runtime();
    let config: ServerConfig = test_config();
    let instances: Vec<Box<dyn Detect>> = vec![Box::new(PanicsOnRed), Box::new(PanicsOnRed)];
    let mut server = rt.block_on(Server::start(config, instances)).unwrap();
    rt.block_on(server.ready()).unwrap();
    let addr: SocketAddr = server.http_addr();
    let (marked, plain) = (png_of([255, 0, 0]), png_of([0, 90, 0]));
    // More marked frames than instances: without containment each would take one down.
    for i in 0..5 {
        let r = http(addr, "POST", "/v1/detect", Some("image/png"), &marked);
        let v = r.json();
        assert_eq!(
            (r.status, v["error"].as_str()),
            (500, Some("internal")),
            "marked frame {i}: {v}"
        );
        assert!(v["message"].as_str().unwrap().contains("panicked"), "{v}");
        let ok = http(addr, "POST", "/v1/detect", Some("image/png"), &plain);
        assert_eq!(ok.status, 200, "after marked frame {i}");
    }
    let ready = http(addr, "GET", "/readyz", None, b"");
    assert_eq!(
        (ready.status, String::from_utf8_lossy(&ready.body).trim()),
        (200, "ready: 2 of 2 model instances live")
    );
    let url = format!("http://{}", server.grpc_addr());
    rt.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(url)
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut client = gazegate_api::v1::gaze_gate_client::GazeGateClient::new(channel.clone());
        let e = client
            .detect(v1::DetectRequest {
                image: marked.clone(),
            })
            .await
            .unwrap_err();
        assert!(
            e.code() == tonic::Code::Internal && e.message().contains("panicked"),
            "{e:?}"
        );
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        let h = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: gazegate_api::SERVICE_NAME.into(),
            })
            .await
            .unwrap();
        assert_eq!(
            h.into_inner().status(),
            tonic_health::pb::health_check_response::ServingStatus::Serving
        );
    });
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    for line in [
        "gazegate_panics_total 6",
        "gazegate_instances_live 2",
        "gazegate_instance_restarts_total 0",
    ] {
        assert!(metrics.contains(line), "{line} not in\n{metrics}");
    }
    rt.block_on(server.shutdown());
}

#[test]
fn serve_refuses_a_duration_that_would_panic_later_naming_its_key() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("serve.toml"), "drain_timeout_s = 1e20\n").unwrap();
    // Refused before the model is read (there is none here).
    for (args, key) in [
        (["--session-idle-s", "1e20"], "sessions.idle_s"),
        (["--config", "serve.toml"], "drain_timeout_s"),
    ] {
        let out = crate::util::gazegate_in(
            &[&["serve", "--model", "missing.onnx"][..], &args[..]].concat(),
            dir.path(),
        );
        let err = crate::util::stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains(key) && err.contains("100000000000000000000 s: must be a duration"),
            "{err}"
        );
    }
    // A count too (issue 37): `--queue 100000000000` aborted allocating 7.2 TB.
    let out = crate::util::gazegate_in(
        &[
            "serve",
            "--model",
            "missing.onnx",
            "--queue",
            "100000000000",
        ],
        dir.path(),
    );
    let err = crate::util::stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("scheduler.queue_capacity")
            && err.contains("100000000000: must be 1..=100000"),
        "{err}"
    );
}

#[test]
fn with_a_token_every_transport_refuses_callers_without_it() {
    let token = "5f0c1e9a7b3d42e8a61c";
    let rt = runtime();
    let mut config = test_config();
    config.token = Some(gazegate_server::Token::new(token).unwrap());
    let server = start(&rt, config);
    let addr = server.http_addr();
    let bearer = format!("Bearer {token}");
    let with = [("Authorization", bearer.as_str())];

    // HTTP: 401 without the token or with another, the probes open.
    for headers in [
        vec![],
        vec![("Authorization", "Bearer 5f0c1e9a7b3d42e8a61d")],
        vec![("Authorization", token)],
    ] {
        for (method, path) in [
            ("POST", "/v1/sessions"),
            ("GET", "/v1/models"),
            ("GET", "/metrics"),
            ("POST", "/v1/detect"),
        ] {
            let r = http_with(
                addr,
                method,
                path,
                Some("application/json"),
                &headers,
                b"{}",
            );
            assert_eq!(
                (r.status, r.json()["error"].as_str()),
                (401, Some("unauthorized")),
                "{method} {path} {headers:?}"
            );
            assert_eq!(
                r.headers.get("www-authenticate").map(String::as_str),
                Some("Bearer")
            );
        }
    }
    for path in ["/healthz", "/readyz"] {
        assert_eq!(
            http(addr, "GET", path, None, b"").status,
            200,
            "{path} stays open for probes"
        );
    }
    let created = http_with(
        addr,
        "POST",
        "/v1/sessions",
        Some("application/json"),
        &with,
        b"{}",
    );
    assert_eq!(created.status, 201);
    let id = created.json()["session_id"].as_str().unwrap().to_string();

    // WebSocket: the upgrade needs it too.
    rt.block_on(async {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let url = format!("ws://{addr}/v1/sessions/{id}/stream");
        let refused = tokio_tungstenite::connect_async(url.clone())
            .await
            .unwrap_err();
        assert!(
            matches!(&refused, tokio_tungstenite::tungstenite::Error::Http(r) if r.status() == 401),
            "{refused:?}"
        );
        let mut req = url.into_client_request().unwrap();
        req.headers_mut()
            .insert("authorization", bearer.parse().unwrap());
        let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
        ws.send(Message::Text(
            r#"{"type":"frame","timestamp_s":0.0}"#.into(),
        ))
        .await
        .unwrap();
        ws.send(Message::Binary(frame_png(1, 32, 24).into()))
            .await
            .unwrap();
        let msg = tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        let v: serde_json::Value = serde_json::from_str(msg.to_text().unwrap()).unwrap();
        assert_eq!(v["session_id"], id.as_str(), "{v}");
    });

    // gRPC: UNAUTHENTICATED without the metadata; health stays open.
    rt.block_on(async {
        let channel =
            tonic::transport::Endpoint::from_shared(format!("http://{}", server.grpc_addr()))
                .unwrap()
                .connect()
                .await
                .unwrap();
        let mut client = gazegate_api::v1::gaze_gate_client::GazeGateClient::new(channel.clone());
        let e = client
            .get_session(v1::GetSessionRequest {
                session_id: id.clone(),
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated, "{e:?}");
        let mut req = tonic::Request::new(v1::GetSessionRequest {
            session_id: id.clone(),
        });
        req.metadata_mut()
            .insert("authorization", bearer.parse().unwrap());
        assert_eq!(
            client
                .get_session(req)
                .await
                .unwrap()
                .into_inner()
                .session_id,
            id
        );
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        assert!(
            health
                .check(tonic_health::pb::HealthCheckRequest {
                    service: gazegate_api::SERVICE_NAME.into()
                })
                .await
                .is_ok()
        );
    });
    rt.block_on(server.shutdown());
}

#[test]
fn serve_refuses_a_non_loopback_address_without_a_token_unless_insecure() {
    let dir = tempfile::tempdir().unwrap();
    let serve = |extra: &[&str]| {
        crate::util::gazegate_in(
            &[
                &["serve", "--model", "missing.onnx", "--http", "0.0.0.0:0"][..],
                extra,
            ]
            .concat(),
            dir.path(),
        )
    };
    let open = serve(&[]);
    assert_eq!(open.status.code(), Some(2));
    assert!(
        crate::util::stderr(&open).contains("0.0.0.0:0 is not a loopback address"),
        "{}",
        crate::util::stderr(&open)
    );
    // With --insecure, or a token, it gets as far as the model (missing here).
    std::fs::write(dir.path().join("token"), "5f0c1e9a7b3d42e8a61c\n").unwrap();
    std::fs::write(dir.path().join("short"), "abc\n").unwrap();
    for extra in [&["--insecure"][..], &["--token-file", "token"][..]] {
        let out = serve(extra);
        let err = crate::util::stderr(&out);
        assert!(
            out.status.code() == Some(2)
                && err.contains("missing.onnx")
                && !err.contains("loopback"),
            "{extra:?}: {err}"
        );
    }
    let short = serve(&["--token-file", "short"]);
    assert!(
        crate::util::stderr(&short).contains("short: invalid token: must be at least 16"),
        "{}",
        crate::util::stderr(&short)
    );
}

/// The test CA and the server certificate it signed for localhost (tests/fixtures/tls).
fn tls_fixture(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/tls")
        .join(name)
}

/// A TLS client connection to `addr` offering `alpn`, trusting `ca` only.
async fn tls_connect(
    addr: SocketAddr,
    ca: &std::path::Path,
    alpn: &[u8],
) -> std::io::Result<tokio_rustls::client::TlsStream<tokio::net::TcpStream>> {
    use tokio_rustls::rustls::{
        self, pki_types::CertificateDer, pki_types::ServerName, pki_types::pem::PemObject,
    };
    let mut roots = rustls::RootCertStore::empty();
    roots
        .add(CertificateDer::from_pem_file(ca).unwrap())
        .unwrap();
    #[allow(deprecated)] // ring's provider, as the server's (see server/src/tls.rs)
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    config.alpn_protocols = vec![alpn.to_vec()];
    let tcp = tokio::net::TcpStream::connect(addr).await?;
    let name = ServerName::try_from("localhost").unwrap();
    tokio_rustls::TlsConnector::from(std::sync::Arc::new(config))
        .connect(name, tcp)
        .await
}

#[test]
fn with_tls_both_transports_serve_only_over_a_verified_handshake_and_a_stalled_one_is_dropped() {
    let rt = runtime();
    let mut config = test_config();
    let mut tls =
        gazegate_server::TlsFiles::new(tls_fixture("localhost.crt"), tls_fixture("localhost.key"));
    tls.handshake_timeout_ms = 300;
    config.tls = Some(tls);
    let server = start(&rt, config);
    let (http_addr, grpc_addr) = (server.http_addr(), server.grpc_addr());
    let ca = tls_fixture("ca.crt");

    rt.block_on(async {
        // HTTPS: a client that trusts the test CA gets /healthz; ALPN said http/1.1.
        let tls = tls_connect(http_addr, &ca, b"http/1.1").await.unwrap();
        assert_eq!(tls.get_ref().1.alpn_protocol(), Some(&b"http/1.1"[..]));
        let (mut send, conn) =
            hyper::client::conn::http1::handshake(hyper_util::rt::TokioIo::new(tls))
                .await
                .unwrap();
        tokio::spawn(conn);
        let req = hyper::Request::get("/healthz")
            .header("host", "localhost")
            .body(http_body_util::Empty::<bytes::Bytes>::new())
            .unwrap();
        assert_eq!(send.send_request(req).await.unwrap().status(), 200);

        // A client that trusts another CA (its own server certificate) refuses the handshake.
        let wrong_ca = tls_fixture("localhost.crt");
        let refused = tls_connect(http_addr, &wrong_ca, b"http/1.1")
            .await
            .unwrap_err();
        assert!(refused.to_string().contains("certificate"), "{refused}");

        // gRPC over TLS with ALPN h2: health and a gazegate call.
        let channel = tonic::transport::Endpoint::from_static("http://localhost")
            .connect_with_connector(tower::service_fn(move |_: tonic::transport::Uri| {
                let ca = tls_fixture("ca.crt");
                async move {
                    tls_connect(grpc_addr, &ca, b"h2")
                        .await
                        .map(hyper_util::rt::TokioIo::new)
                }
            }))
            .await
            .unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
        assert!(
            health
                .check(tonic_health::pb::HealthCheckRequest {
                    service: gazegate_api::SERVICE_NAME.into()
                })
                .await
                .is_ok()
        );
        let mut client = v1::gaze_gate_client::GazeGateClient::new(channel);
        let created = client
            .create_session(v1::CreateSessionRequest::default())
            .await
            .unwrap()
            .into_inner();
        assert!(!created.session_id.is_empty());
    });

    // Plain HTTP to the TLS port gets no HTTP answer.
    let mut plain = TcpStream::connect(http_addr).unwrap();
    plain
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .unwrap();
    plain
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut answer = Vec::new();
    let _ = plain.read_to_end(&mut answer);
    assert!(
        !answer.starts_with(b"HTTP/1.1 200"),
        "{}",
        String::from_utf8_lossy(&answer)
    );

    // A client that connects and never says hello is closed at the handshake deadline, on both.
    for addr in [http_addr, grpc_addr] {
        let mut silent = TcpStream::connect(addr).unwrap();
        assert!(
            closed_within(&mut silent, Duration::from_secs(5)),
            "{addr}: a stalled handshake was not dropped"
        );
    }
    rt.block_on(server.shutdown());
}

#[test]
fn serve_names_a_bad_tls_file_and_wants_both_halves() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("junk.pem"), "not a certificate\n").unwrap();
    let serve = |extra: &[&str]| {
        crate::util::gazegate_in(
            &[&["serve", "--model", "missing.onnx"][..], extra].concat(),
            dir.path(),
        )
    };
    let half = serve(&["--tls-cert", "junk.pem"]);
    assert_eq!(half.status.code(), Some(2));
    assert!(
        crate::util::stderr(&half).contains("--tls-key"),
        "{}",
        crate::util::stderr(&half)
    );
    let key = tls_fixture("localhost.key");
    let junk = serve(&["--tls-cert", "junk.pem", "--tls-key", key.to_str().unwrap()]);
    let err = crate::util::stderr(&junk);
    assert!(
        junk.status.code() == Some(2)
            && err.contains("junk.pem")
            && err.contains("no PEM certificate"),
        "{err}"
    );
    // A certificate with a key that is not its own.
    let other_key = dir.path().join("other.key");
    std::fs::write(&other_key, "-----BEGIN PRIVATE KEY-----\nMIGHAgEAMBMGByqGSM49AgEGCCqGSM49AwEHBG0wawIBAQQgK0xbIVcOcTxeQBkq\n-----END PRIVATE KEY-----\n").unwrap();
    let cert = tls_fixture("localhost.crt");
    let mismatched = serve(&[
        "--tls-cert",
        cert.to_str().unwrap(),
        "--tls-key",
        "other.key",
    ]);
    let err = crate::util::stderr(&mismatched);
    assert!(
        mismatched.status.code() == Some(2) && err.contains("other.key"),
        "{err}"
    );
}

#[test]
fn a_short_soak_answers_every_frame_keeps_memory_flat_and_leaves_no_session_or_stream() {
    // docs/hardening.md's soak is 1e5 frames at 320 (`gazegate bench soak`); this one is 2,000 at
    // 64, with the same attackers.
    let dir = tempfile::tempdir().unwrap();
    let out = crate::util::gazegate_in(
        &[
            "bench",
            "soak",
            "--soak-frames",
            "2000",
            "--soak-imgsz",
            "64",
            "--json",
            "soak.json",
        ],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}\n{}",
        crate::util::stdout(&out),
        crate::util::stderr(&out)
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("soak.json")).unwrap())
            .unwrap();
    let r = &doc["results"][0]["params"]["report"];
    assert_eq!(r["frames"], 2000, "{r}");
    // Both transports ran, and every frame of the one budget was answered.
    let mut answered = 0;
    for transport in ["http", "grpc"] {
        let c = &r[transport];
        assert_eq!(
            c["failed"], 0,
            "{transport}: a request was not answered: {r}"
        );
        let n = ["decisions", "refused", "timed_out", "dropped"]
            .iter()
            .map(|k| c[k].as_u64().unwrap())
            .sum::<u64>();
        assert!(
            n > 0 && c["decisions"].as_u64().unwrap() > 0,
            "{transport}: {r}"
        );
        answered += n;
    }
    assert_eq!(answered, 2000, "{r}");
    // The attackers' sessions and WebSockets count too.
    assert!(
        r["live_during"]["sessions"].as_f64().unwrap()
            >= r["live_before"]["sessions"].as_f64().unwrap() + 8.0,
        "{r}"
    );
    assert!(
        r["live_during"]["streams"].as_f64().unwrap() >= 8.0,
        "one subscriber per session: {r}"
    );
    // Issue 37's attackers ran beside it, and the probes on new connections were all answered.
    let a = &r["attacks"];
    for probe in ["healthz", "grpc_health"] {
        assert!(a[probe]["sent"].as_u64().unwrap() > 0, "{probe}: {a}");
        assert_eq!(a[probe]["failed"], 0, "{probe}: {a}");
    }
    assert!(
        a["silent_grpc"]["closed_by_server"].as_u64().unwrap() > 0,
        "{a}"
    );
    assert!(
        a["icc_frames"]["by_status"]["200"].as_u64().unwrap() > 0,
        "{a}"
    );
    assert_eq!(a["icc_frames"]["failed"], 0, "{a}");
    let ws = &a["websockets"];
    assert!(ws["refused"]["503"].as_u64().unwrap() > 0, "{a}");
    assert!(
        ws["accepted"]["opened"].as_u64().unwrap() <= 8 * ws["rounds"].as_u64().unwrap(),
        "at most max_subscribers WebSockets a session: {a}"
    );
    assert!(
        a["gaze"]["by_status"]["422"].as_u64().unwrap() > 0,
        "t = 1e300 refused: {a}"
    );
    let fds = r["descriptors"]["max"].as_u64().unwrap();
    assert!(
        fds > 100 && fds <= 832,
        "the caps and the reserve bound the descriptors: {r}"
    );
    assert_eq!(
        r["live_after"], r["live_before"],
        "sessions or stream tasks outlived their clients: {r}"
    );
    assert!(r["settled_s"].as_f64().is_some(), "{r}");
    assert!(r["memory"]["samples"].as_u64().unwrap() >= 10, "{r}");
    assert_eq!(doc["results"][0]["params"]["passed"], true, "{r}");
}

/// `gazegate ARGS` in `dir` with `GAZEGATE_TOKEN` set to `token` (or unset).
fn gazegate_with_token(
    args: &[&str],
    dir: &std::path::Path,
    token: Option<&str>,
) -> std::process::Output {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_gazegate"));
    cmd.args(args)
        .current_dir(dir)
        .env_remove("GAZEGATE_TOKEN")
        .env_remove("GAZEGATE_TOKEN_FILE");
    if let Some(t) = token {
        cmd.env("GAZEGATE_TOKEN", t);
    }
    cmd.output().expect("run gazegate")
}

#[test]
fn control_and_replay_send_the_token_of_a_server_that_wants_one() {
    // `deploy.md` showed a token on `serve` beside a `control` that could not send one (issue 37).
    let token = "5f0c1e9a7b3d42e8a61c";
    let dir = synth_recording();
    let root = dir.path();
    std::fs::write(root.join("token"), format!("{token}\n")).unwrap();
    let rt = runtime();
    let mut config = offline_config();
    config.token = Some(gazegate_server::Token::new(token).unwrap());
    let server = start(&rt, config);
    let url = format!("http://{}", server.grpc_addr());
    let replay = |token: Option<&str>, file: bool| {
        let mut args = vec![
            "replay", "rec", "--server", &url, "--fps", "50", "--out", "t.csv",
        ];
        if file {
            args.extend(["--token-file", "token"]);
        }
        gazegate_with_token(&args, root, token)
    };
    let refused = replay(None, false);
    assert!(!refused.status.success());
    assert!(
        crate::util::stderr(&refused)
            .to_lowercase()
            .contains("token"),
        "{}",
        crate::util::stderr(&refused)
    );
    for (env, file) in [(Some(token), false), (None, true)] {
        let out = replay(env, file);
        replayed_every_frame(&out);
    }
    // control follows a session of the server: it connects only with the token.
    let id = server
        .core()
        .create_session(Default::default(), None)
        .unwrap()
        .id
        .clone();
    let control = |token: Option<&str>| {
        let args = [
            "control",
            "--server",
            &url,
            "--session",
            &id,
            "--device",
            "sim",
            "--duration-s",
            "0.5",
        ];
        gazegate_with_token(&args, root, token)
    };
    let without = control(None);
    assert!(
        without.status.success(),
        "{}",
        crate::util::stderr(&without)
    );
    assert!(
        crate::util::stdout(&without).contains("gate service: 0 connections"),
        "{}",
        crate::util::stdout(&without)
    );
    let with = control(Some(token));
    assert!(with.status.success(), "{}", crate::util::stderr(&with));
    let line = crate::util::stdout(&with);
    assert!(
        line.contains("gate service: 1 connections")
            || line.contains("gate service: 2 connections"),
        "{line}"
    );
    rt.block_on(server.shutdown());
}

#[test]
fn control_and_replay_reach_a_tls_service_trusting_the_given_ca() {
    let token = "5f0c1e9a7b3d42e8a61c";
    let dir = synth_recording();
    let root = dir.path();
    let rt = runtime();
    let mut config = offline_config();
    config.token = Some(gazegate_server::Token::new(token).unwrap());
    config.tls = Some(gazegate_server::TlsFiles::new(
        tls_fixture("localhost.crt"),
        tls_fixture("localhost.key"),
    ));
    let server = start(&rt, config);
    // The certificate names localhost.
    let url = format!("https://localhost:{}", server.grpc_addr().port());
    let ca = tls_fixture("ca.crt");
    let ca = ca.to_str().unwrap();
    let replay = |trust: bool| {
        let mut args = vec![
            "replay", "rec", "--server", &url, "--fps", "50", "--out", "t.csv", "--wait-s", "0",
        ];
        if trust {
            args.extend(["--tls-ca", ca]);
        }
        gazegate_with_token(&args, root, Some(token))
    };
    let untrusted = replay(false);
    assert!(
        !untrusted.status.success(),
        "a server whose CA is not given is not trusted"
    );
    let out = replay(true);
    replayed_every_frame(&out);
    let id = server
        .core()
        .create_session(Default::default(), None)
        .unwrap()
        .id
        .clone();
    let args = [
        "control",
        "--server",
        &url,
        "--session",
        &id,
        "--tls-ca",
        ca,
        "--device",
        "sim",
        "--duration-s",
        "0.5",
    ];
    let ctl = gazegate_with_token(&args, root, Some(token));
    assert!(ctl.status.success(), "{}", crate::util::stderr(&ctl));
    let line = crate::util::stdout(&ctl);
    assert!(
        !line.contains("gate service: 0 connections") && line.contains("gate service: "),
        "{line}"
    );
    rt.block_on(server.shutdown());
}

/// A folder holding `rec`, a 4-frame `dataset synth` recording.
fn synth_recording() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "dataset", "synth", "--out", "rec", "--images", "4", "--seed", "3", "--imgsz", "96,72",
    ];
    let synth = crate::util::gazegate_in(&args, dir.path());
    assert!(synth.status.success(), "{}", crate::util::stderr(&synth));
    dir
}

/// `replay` of [`synth_recording`] succeeded and answered its 4 frames.
fn replayed_every_frame(out: &std::process::Output) {
    assert!(out.status.success(), "{}", crate::util::stderr(out));
    let text = crate::util::stdout(out);
    assert!(text.contains("replayed 4 frames"), "{text}");
}
