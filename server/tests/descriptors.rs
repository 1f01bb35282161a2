//! The descriptor reserve (issue 37, item 2): `Server::start` makes room for both connection caps
//! and a reserve under `RLIMIT_NOFILE`, or refuses naming the numbers. Its own test binary: it
//! lowers this process's limits, which would reach any test sharing the process.

use gazegate_server::{Server, ServerConfig};

mod support;
use support::FINDS_NOTHING;

fn limits() -> (u64, u64) {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given.
    assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) }, 0);
    (lim.rlim_cur, lim.rlim_max)
}

fn set_limits(cur: u64, max: u64) {
    let lim = libc::rlimit {
        rlim_cur: cur,
        rlim_max: max,
    };
    // SAFETY: setrlimit reads the struct it is given.
    assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &lim) }, 0);
}

fn config(http: usize, grpc: usize) -> ServerConfig {
    let mut c = ServerConfig {
        http: "127.0.0.1:0".parse().unwrap(),
        grpc: "127.0.0.1:0".parse().unwrap(),
        warmup_runs: 1,
        ..Default::default()
    };
    c.http_limits.max_connections = http;
    c.grpc_limits.max_connections = grpc;
    c
}

#[test]
fn the_connection_caps_and_a_reserve_must_fit_the_descriptor_limit() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        // 150 open at most now, 200 after raising: the defaults (512 + 256 + 64) cannot fit.
        set_limits(150, 200);
        let e = Server::start(config(512, 256), vec![Box::new(FINDS_NOTHING)])
            .await
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("need 832 file descriptors") && e.contains("may open 150 (hard limit 200)"),
            "{e}"
        );
        // 64 + 64 + 64 = 192 fits under the hard limit: the soft one is raised to it.
        let server = Server::start(config(64, 64), vec![Box::new(FINDS_NOTHING)])
            .await
            .unwrap();
        assert_eq!(limits(), (192, 200));
        server.shutdown().await;
    });
}
