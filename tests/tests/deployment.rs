//! The aggregator as a real fleet deploys it, in real processes over Zenoh on loopback: one
//! aggregator per site with a query across both, an archive whose disk fills up, and links
//! secured with mutual TLS and passwords (the example configurations of `config/`).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use fleet_core::stats::FleetStatsOf;
use fleet_proto::report::RunReport;
use fleet_proto::stats::{FleetStats, StatsFilter};
use fleet_tests::{
    acknowledgements, assert_close, bin, free_port, put_report, run_report, show_logs, stats,
    wait_alive, wait_status, Proc,
};
use nix::sys::signal::Signal;

fn loopback(listen: Option<u16>, connect: &[u16]) -> zenoh::Config {
    fleet_edge::ZenohArgs::loopback(listen, connect)
        .to_config()
        .expect("config")
}

/// `fleet-aggregator run` named `name`, listening on `port`, archiving into `dir/<name>`.
fn aggregator_command(dir: &Path, name: &str, port: u16) -> Command {
    let mut cmd = Command::new(bin("fleet-aggregator"));
    cmd.args(["run", "--name", name])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--no-multicast-scouting", "--resync", "3600"])
        .arg("--archive")
        .arg(dir.join(name));
    cmd
}

/// `fleet-aggregator stats` with `args`; its JSON output and its standard error.
fn stats_command(args: &[&str], cwd: &Path) -> (Result<FleetStats, String>, String) {
    let out = Command::new(bin("fleet-aggregator"))
        .arg("stats")
        .args(args)
        .args(["--format", "json", "--timeout", "3"])
        .current_dir(cwd)
        .output()
        .expect("fleet-aggregator stats runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    if !out.status.success() {
        return (Err(stderr.clone()), stderr);
    }
    (
        serde_json::from_slice(&out.stdout).map_err(|e| e.to_string()),
        stderr,
    )
}

/// Two sites, each with its own aggregator and archive. One robot worked at both sites, so
/// both aggregators hold its runs: a fleet query merges the two run sets and counts each run
/// once, equal to the statistics of the distinct reports computed directly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_aggregators_one_query_counts_each_run_once() {
    let dir = tempfile::tempdir().unwrap();
    let (port_a, port_b) = (free_port(), free_port());
    let _a = Proc::spawn(
        "site-a",
        &mut aggregator_command(dir.path(), "site-a", port_a),
        &dir.path().join("site-a.log"),
    );
    let _b = Proc::spawn(
        "site-b",
        &mut aggregator_command(dir.path(), "site-b", port_b),
        &dir.path().join("site-b.log"),
    );
    // Each site's robots reach their own aggregator only.
    let site_a = zenoh::open(loopback(None, &[port_a])).await.unwrap();
    let site_b = zenoh::open(loopback(None, &[port_b])).await.unwrap();
    wait_alive(&site_a, "fleet/aggregators/site-a/alive").await;
    wait_alive(&site_b, "fleet/aggregators/site-b/alive").await;

    let only_a: Vec<RunReport> = (0..3)
        .map(|k| run_report("a1", &format!("a1-{k}"), "dwa", 10.0 + k as f64))
        .collect();
    let only_b: Vec<RunReport> = (0..2)
        .map(|k| run_report("b1", &format!("b1-{k}"), "rpp", 20.0 + 3.0 * k as f64))
        .collect();
    let both: Vec<RunReport> = (0..2)
        .map(|k| run_report("roamer", &format!("r-{k}"), "dwa", 30.0 + 5.0 * k as f64))
        .collect();
    for r in &only_a {
        put_report(&site_a, r).await;
    }
    for r in &only_b {
        put_report(&site_b, r).await;
    }
    for r in &both {
        put_report(&site_a, r).await;
        put_report(&site_b, r).await;
    }
    let a = wait_status(&site_a, "site-a", Duration::from_secs(20), |s| {
        s["runs"] == 5
    })
    .await;
    let b = wait_status(&site_b, "site-b", Duration::from_secs(20), |s| {
        s["runs"] == 4
    })
    .await;
    assert_eq!(a["runs"], 5, "{a}\n{}", show_logs(dir.path()));
    assert_eq!(b["runs"], 4, "{b}\n{}", show_logs(dir.path()));

    // Asked separately, the sites overlap: 5 + 4 runs for 7 distinct ones.
    let mut separately = Vec::new();
    for site in [&site_a, &site_b] {
        separately.extend(stats(site).await.iter().map(|s| s.runs));
    }
    assert_eq!(separately, vec![5, 4]);

    let distinct: Vec<RunReport> = only_a.iter().chain(&only_b).chain(&both).cloned().collect();
    let connect = [
        "--connect",
        &format!("tcp/127.0.0.1:{port_a}"),
        "--connect",
        &format!("tcp/127.0.0.1:{port_b}"),
        "--no-multicast-scouting",
    ];
    let (merged, stderr) = stats_command(&connect, dir.path());
    let merged = merged.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(merged.runs, 7, "{stderr}");
    assert_close(
        &merged,
        &FleetStats::from_reports(&StatsFilter::default(), &distinct),
    );
    assert!(
        stderr.contains("2 aggregators") && stderr.contains("7 distinct"),
        "the merge says what it did: {stderr}"
    );
    let dwa = merged.planners.iter().find(|p| p.planner == "dwa").unwrap();
    assert_eq!((dwa.runs, dwa.robots), (5, 2));

    // A filtered query merges the same way.
    let mut args = connect.to_vec();
    args.extend(["--planner", "dwa"]);
    let (filtered, stderr) = stats_command(&args, dir.path());
    let filtered = filtered.unwrap_or_else(|e| panic!("{e}"));
    let filter = StatsFilter {
        planner: vec!["dwa".into()],
        ..StatsFilter::default()
    };
    assert_eq!(filtered.runs, 5, "{stderr}");
    assert_close(&filtered, &FleetStats::from_reports(&filter, &distinct));
}

/// A second aggregator started on the archive folder of a running one fails at once, with an
/// error naming the folder and the process holding it, and touches nothing there: the first
/// one's live file (unfinished, so a startup recovery would rewrite it) keeps its inode and
/// bytes, and the first aggregator still archives and acknowledges.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_aggregator_on_the_same_archive_folder_fails_and_touches_nothing() {
    use std::os::unix::fs::MetadataExt;
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let first = Proc::spawn(
        "first",
        &mut aggregator_command(dir.path(), "shared", port),
        &dir.path().join("first.log"),
    );
    let client = zenoh::open(loopback(None, &[port])).await.unwrap();
    wait_alive(&client, "fleet/aggregators/shared/alive").await;
    let (_sub, acks) = acknowledgements(&client).await;
    put_report(&client, &run_report("bot1", "r1", "dwa", 10.0)).await;
    let ack = acks.recv_timeout(Duration::from_secs(10));
    assert_eq!(
        ack.as_deref(),
        Ok("fleet/robots/bot1/runs/r1/ack"),
        "{}",
        show_logs(dir.path())
    );
    let folder = dir.path().join("shared");
    let files = fleet_aggregator::archive::files_in(&folder).unwrap();
    assert_eq!(files.len(), 1, "{files:?}");
    let live = &files[0];
    let (inode, bytes) = (
        std::fs::metadata(live).unwrap().ino(),
        std::fs::read(live).unwrap(),
    );
    assert!(!fleet_aggregator::archive::is_finished(live).unwrap());

    // The same folder, another port.
    let out = tokio::task::spawn_blocking({
        let mut cmd = aggregator_command(dir.path(), "shared", free_port());
        move || {
            let mut child = cmd
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("the second aggregator starts");
            let deadline = std::time::Instant::now() + Duration::from_secs(20);
            while child.try_wait().ok().flatten().is_none() {
                if std::time::Instant::now() > deadline {
                    let _ = child.kill();
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            child.wait_with_output().expect("its output")
        }
    })
    .await
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the second one fails: {stderr}");
    assert!(
        stderr.contains(&folder.display().to_string())
            && stderr.contains(&format!("pid {}", first.child.id()))
            && stderr.contains("in use by another aggregator"),
        "the error names the folder and the other process: {stderr}"
    );
    assert_eq!(
        fleet_aggregator::archive::files_in(&folder).unwrap(),
        files,
        "no file added"
    );
    assert_eq!(
        std::fs::metadata(live).unwrap().ino(),
        inode,
        "not replaced"
    );
    assert_eq!(std::fs::read(live).unwrap(), bytes, "not rewritten");

    // The first one goes on.
    put_report(&client, &run_report("bot1", "r2", "dwa", 11.0)).await;
    let ack = acks.recv_timeout(Duration::from_secs(10));
    assert_eq!(
        ack.as_deref(),
        Ok("fleet/robots/bot1/runs/r2/ack"),
        "{}",
        show_logs(dir.path())
    );
    drop(first);
}

/// A report as big as the bounds let one be (`fleet_proto::bounds`), of incompressible text:
/// the longest reason, 16 labels and 64 rejected topics of random characters, about 21 KiB.
fn big_report(robot: &str, run_id: &str) -> RunReport {
    use fleet_proto::bounds::{MAX_NAME, MAX_REASON, MAX_REJECTED_TOPICS};
    use fleet_proto::task::{MAX_LABELS, MAX_LABEL_VALUE};
    let mut r = run_report(robot, run_id, "dwa", 12.0);
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15 ^ run_id.len() as u64;
    let mut text = |n: usize| -> String {
        (0..n)
            .map(|_| {
                // xorshift64: text zstd cannot shrink much.
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                char::from(b'!' + (x % 90) as u8)
            })
            .collect()
    };
    r.reason = text(MAX_REASON);
    for k in 0..MAX_LABELS {
        r.labels.insert(format!("k{k}"), text(MAX_LABEL_VALUE));
    }
    for _ in 0..MAX_REJECTED_TOPICS {
        r.rejected_messages.insert(text(MAX_NAME), 1);
    }
    assert_eq!(fleet_proto::bounds::check_report(&r), Ok(()));
    r
}

/// The archive's disk fills up mid-session (the aggregator runs under a file-size limit, so
/// its writes fail as on a full disk): the report that did not fit and every later one are
/// counted but never acknowledged, so the agents keep them; the status says why; the report
/// archived before is still in the file; the program ends with an error.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn when_the_archive_disk_fills_reports_are_counted_but_not_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let inner = aggregator_command(dir.path(), "full", port);
    // bash counts `ulimit -f` in KiB; an ignored SIGXFSZ turns the limit into EFBIG errors.
    let mut cmd = Command::new("bash");
    cmd.arg("-c")
        .arg("ulimit -f 256; trap '' XFSZ; exec \"$0\" \"$@\"")
        .arg(inner.get_program())
        .args(inner.get_args());
    let mut agg = Proc::spawn("full", &mut cmd, &dir.path().join("full.log"));
    let client = zenoh::open(loopback(None, &[port])).await.unwrap();
    wait_alive(&client, "fleet/aggregators/full/alive").await;
    let (_sub, acks) = acknowledgements(&client).await;
    let ack_of = |robot: &str, run: &str| format!("fleet/robots/{robot}/runs/{run}/ack");

    // Before the disk fills: archived, then acknowledged.
    put_report(&client, &run_report("bot1", "before", "dwa", 10.0)).await;
    let first = acks.recv_timeout(Duration::from_secs(10));
    assert_eq!(
        first,
        Ok(ack_of("bot1", "before")),
        "{}",
        show_logs(dir.path())
    );

    // Reports as big as they may be, until one does not fit: it, and every later one, is
    // counted but not acknowledged.
    let mut big = Vec::new();
    let s = loop {
        let r = big_report("bot1", &format!("big{}", big.len()));
        put_report(&client, &r).await;
        big.push(r);
        let n = big.len() + 1;
        let s = wait_status(&client, "full", Duration::from_secs(20), |s| s["runs"] == n).await;
        assert_eq!(s["runs"], n, "{s}\n{}", show_logs(dir.path()));
        if !s["archive_error"].is_null() || big.len() > 100 {
            break s;
        }
    };
    let n = big.len() as u64;
    assert_eq!(s["not_archived"], 1, "{s}");
    assert_eq!(
        s["acknowledged"], n,
        "before and the big ones that fit: {s}"
    );
    let why = s["archive_error"].as_str().unwrap_or_default().to_owned();
    assert!(why.contains("too large"), "the status says why: {why}");
    let acked_before = acks.try_iter().count() as u64;
    put_report(&client, &run_report("bot2", "after", "rpp", 14.0)).await;
    // Offered again (an agent's spool resync): counted once, still not acknowledged.
    let failed = big.last().cloned().expect("a report that did not fit");
    put_report(&client, &failed).await;
    let s = wait_status(&client, "full", Duration::from_secs(20), |s| {
        s["runs"] == n + 2 && s["duplicate_reports"] == 1
    })
    .await;
    assert_eq!(
        (&s["runs"], &s["not_archived"], &s["duplicate_reports"]),
        (&(n + 2).into(), &2.into(), &1.into()),
        "{s}"
    );
    assert_eq!(s["acknowledged"], n, "{s}");
    assert_eq!(stats(&client).await[0].runs, n + 2);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let later: Vec<String> = acks.try_iter().collect();
    assert!(
        later.is_empty(),
        "no acknowledgement after the failure ({acked_before} before it): {later:?}"
    );

    // The program ends with the error; the report archived before the failure reads back.
    let status = agg.signal_and_wait(Signal::SIGTERM);
    assert!(!status.success(), "a failed archive is a failed session");
    let log = std::fs::read_to_string(dir.path().join("full.log")).unwrap();
    assert!(log.contains("too large"), "{log}");
    let files = fleet_aggregator::archive::files_in(&dir.path().join("full")).unwrap();
    assert_eq!(files.len(), 1, "{files:?}");
    let copy = dir.path().join("copy.mcap");
    std::fs::copy(&files[0], &copy).unwrap();
    fleet_aggregator::archive::recover(&copy).unwrap();
    let contents = fleet_aggregator::archive::read_archive(&copy).unwrap();
    let runs: BTreeSet<String> = contents.reports.into_iter().map(|r| r.run_id).collect();
    let mut want: BTreeSet<String> = big[..big.len() - 1]
        .iter()
        .map(|r| r.run_id.clone())
        .collect();
    want.insert("before".to_owned());
    assert_eq!(runs, want);
}

/// The example configurations shipped in `config/`.
fn shipped_config(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(name)
}

/// Runs the shipped `config/make-certs.sh DIR NAME...` (OpenSSL, as `config/README.md` shows).
fn make_certs(dir: &Path, names: &[&str]) {
    let status = Command::new("bash")
        .arg(shipped_config("make-certs.sh"))
        .arg(dir)
        .args(names)
        .status()
        .expect("bash runs");
    assert!(status.success(), "make-certs.sh {names:?}");
}

/// `fleet-aggregator run` named `secure` with the shipped `aggregator-secure.json5`, listening
/// over TLS on `port`, started in `dir` (where its certificates and credentials are).
fn secure_aggregator(dir: &Path, port: u16) -> Proc {
    let mut cmd = Command::new(bin("fleet-aggregator"));
    cmd.args(["run", "--name", "secure", "--resync", "3600"])
        .arg("--config")
        .arg(shipped_config("aggregator-secure.json5"))
        .args(["--listen", &format!("tls/127.0.0.1:{port}")])
        .args(["--archive", "archive"])
        .current_dir(dir);
    Proc::spawn("secure", &mut cmd, &dir.join("secure.log"))
}

/// `fleet-aggregator stats` over TLS to `port`, with the shipped robot configuration (its
/// certificate paths are relative to `dir`, where it starts): the statistics and stderr.
fn secure_stats(dir: &Path, port: u16) -> (FleetStats, String) {
    let (served, stderr) = stats_command(
        &[
            "--config",
            shipped_config("agent-secure.json5").to_str().unwrap(),
            "--connect",
            &format!("tls/127.0.0.1:{port}"),
        ],
        dir,
    );
    (served.unwrap_or_else(|e| panic!("{e}\n{stderr}")), stderr)
}

/// A robot's Zenoh configuration: the shipped `agent-secure.json5`, connecting to `port` on
/// loopback, with the certificate `cert` (`None`: no client certificate) and the shipped
/// password or none.
fn robot_config(certs: &Path, port: u16, cert: Option<&str>, password: bool) -> zenoh::Config {
    let mut config = zenoh::Config::from_file(shipped_config("agent-secure.json5")).unwrap();
    set_tls(&mut config, certs, port, cert);
    if !password {
        config.insert_json5("transport/auth/usrpwd", "{}").unwrap();
    }
    config
}

/// The shipped `agent-secure.json5` made into robot `name`'s (its certificate, its user and
/// the password of `credentials.txt`), connecting to `port` on loopback: what a fleet member
/// holds, and all an insider needs.
fn member_config(certs: &Path, port: u16, name: &str, password: &str) -> zenoh::Config {
    let mut config = zenoh::Config::from_file(shipped_config("agent-secure.json5")).unwrap();
    set_tls(&mut config, certs, port, Some(name));
    let auth = format!(r#"{{ user: "{name}", password: "{password}" }}"#);
    config.insert_json5("transport/auth/usrpwd", &auth).unwrap();
    config
}

/// Points `config` at `port` on loopback over TLS, with the fleet CA of `certs` and the
/// certificate `cert` (`None`: no client certificate).
fn set_tls(config: &mut zenoh::Config, certs: &Path, port: u16, cert: Option<&str>) {
    let mut set = |key: &str, value: String| config.insert_json5(key, &value).unwrap();
    set("connect/endpoints", format!(r#"["tls/127.0.0.1:{port}"]"#));
    let path = |file: String| format!("{:?}", certs.join(file).display().to_string());
    set(
        "transport/link/tls/root_ca_certificate",
        path("fleet-ca.pem".into()),
    );
    match cert {
        Some(name) => {
            set(
                "transport/link/tls/connect_certificate",
                path(format!("{name}.pem")),
            );
            set(
                "transport/link/tls/connect_private_key",
                path(format!("{name}-key.pem")),
            );
        }
        None => set("transport/link/tls/enable_mtls", "false".into()),
    }
}

/// An aggregator started with the shipped `aggregator-secure.json5` (mutual TLS, passwords)
/// takes reports from a robot with a certificate of the fleet's CA and the password, and
/// serves it and the `stats` command over TLS; a peer over plain TCP, with a certificate of
/// another CA, without a certificate, or without the password can neither publish nor read.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_mutual_tls_only_the_fleets_robots_publish_and_read() {
    let dir = tempfile::tempdir().unwrap();
    let certs = dir.path().join("certs");
    make_certs(&certs, &["aggregator", "bot1"]);
    // A certificate from another authority.
    let rogue = dir.path().join("rogue");
    make_certs(&rogue, &["intruder"]);
    for file in ["intruder.pem", "intruder-key.pem"] {
        std::fs::copy(rogue.join(file), certs.join(file)).unwrap();
    }
    // The peers the aggregator accepts, as `credentials.txt.example` shows.
    std::fs::write(dir.path().join("credentials.txt"), "bot1:change-me-too\n").unwrap();

    let port = free_port();
    let _agg = secure_aggregator(dir.path(), port);

    let robot = zenoh::open(robot_config(&certs, port, Some("bot1"), true))
        .await
        .unwrap();
    let alive = tokio::time::timeout(
        Duration::from_secs(20),
        wait_alive(&robot, "fleet/aggregators/secure/alive"),
    )
    .await;
    assert!(alive.is_ok(), "no link: {}", show_logs(dir.path()));
    let key = "fleet/robots/bot1/runs/tls-1/report";
    let probe = robot.declare_publisher(key).await.unwrap();
    while !probe.matching_status().await.unwrap().matching() {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    put_report(&robot, &run_report("bot1", "tls-1", "dwa", 10.0)).await;

    let intruders = [
        ("plain TCP", loopback(None, &[port])),
        (
            "another CA",
            robot_config(&certs, port, Some("intruder"), true),
        ),
        ("no certificate", robot_config(&certs, port, None, true)),
        (
            "no password",
            robot_config(&certs, port, Some("bot1"), false),
        ),
    ];
    for (k, (what, config)) in intruders.into_iter().enumerate() {
        let Ok(session) = zenoh::open(config).await else {
            continue; // refused outright
        };
        put_report(
            &session,
            &run_report("intruder", &format!("x{k}"), "dwa", 1.0),
        )
        .await;
        let alive = session
            .liveliness()
            .get("fleet/aggregators/secure/alive")
            .timeout(Duration::from_secs(1))
            .await
            .unwrap();
        assert!(alive.recv_async().await.is_err(), "{what}: sees nothing");
        assert!(stats(&session).await.is_empty(), "{what}: reads nothing");
        let _ = session.close().await;
    }

    let s = wait_status(&robot, "secure", Duration::from_secs(10), |s| {
        s["runs"] == 1 && s["acknowledged"] == 1
    })
    .await;
    assert_eq!(s["runs"], 1, "{s}\n{}", show_logs(dir.path()));
    assert_eq!(s["acknowledged"], 1, "archived and acknowledged: {s}");
    // The statistics command over the same TLS link, with the shipped robot configuration
    // (its certificate paths are relative to where it starts).
    let (served, _) = secure_stats(dir.path(), port);
    assert_eq!(served.runs, 1);
    assert_eq!(served.planners[0].robots, 1, "only bot1's run counts");
    let (plain, _) = stats_command(
        &[
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--no-multicast-scouting",
        ],
        dir.path(),
    );
    let refused = plain.unwrap_err();
    assert!(refused.contains("no aggregator answered"), "{refused}");
}

/// The access rules of the shipped secure configurations. Robot `bot2`, with its own valid
/// certificate and password, connects to the aggregator as a client (so that the aggregator
/// routes what it sends on) and tries to act as `bot1` and as an aggregator: its report under
/// bot1's name, its acknowledgement of a bot1 run, its aggregator token and its answer on
/// `fleet/stats` never get through; its own report does. Meanwhile a real `fleet-agent` for
/// bot1, with the shipped agent configuration, reads its robot's topics from a local bridge
/// over plain TCP on loopback, and its run is archived and acknowledged under the same rules.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn under_the_shipped_access_rules_a_robot_cannot_act_as_another_or_as_an_aggregator() {
    let dir = tempfile::tempdir().unwrap();
    let certs = dir.path().join("certs");
    make_certs(&certs, &["aggregator", "bot1", "bot2"]);
    std::fs::copy(
        shipped_config("credentials.txt.example"),
        dir.path().join("credentials.txt"),
    )
    .unwrap();
    let port = free_port();
    let _agg = secure_aggregator(dir.path(), port);

    // bot1's own view of the fleet: its acknowledgements, as its agent subscribes to them.
    // A client, so that the aggregator routes to it what its peers send.
    let mut watcher = member_config(&certs, port, "bot1", "change-me-too");
    watcher.insert_json5("mode", r#""client""#).unwrap();
    let watcher = open_client(watcher).await;
    let alive = tokio::time::timeout(
        Duration::from_secs(20),
        wait_alive(&watcher, "fleet/aggregators/secure/alive"),
    )
    .await;
    assert!(alive.is_ok(), "no link: {}", show_logs(dir.path()));
    let (ack_tx, acks) = flume::unbounded::<String>();
    let _acks = watcher
        .declare_subscriber("fleet/robots/bot1/runs/*/ack")
        .callback(move |s| {
            let _ = ack_tx.send(s.key_expr().to_string());
        })
        .await
        .unwrap();

    // bot1: its robot's bridge on loopback, and a real agent with the shipped configuration.
    let bridge_port = free_port();
    // Zenoh's user and password hold for every link of a session: the bridge knows bot1's.
    let mut bridge = loopback(Some(bridge_port), &[]);
    let dictionary = format!(
        "{:?}",
        dir.path().join("credentials.txt").display().to_string()
    );
    let auth = format!(r#"{{ user: "bridge", password: "local", dictionary_file: {dictionary} }}"#);
    bridge.insert_json5("transport/auth/usrpwd", &auth).unwrap();
    let bridge = zenoh::open(bridge).await.unwrap();
    let mut cmd = Command::new(bin("fleet-agent"));
    cmd.args([
        "run",
        "--robot",
        "bot1",
        "--planner",
        "dwa",
        "--namespace",
        "bot1",
    ])
    .arg("--config")
    .arg(shipped_config("agent-secure.json5"))
    .args(["--connect", &format!("tls/127.0.0.1:{port}")])
    .args(["--connect", &format!("tcp/127.0.0.1:{bridge_port}")])
    .args(["--spool", "spool-bot1"])
    .current_dir(dir.path());
    let _agent = Proc::spawn("bot1", &mut cmd, &dir.path().join("bot1.log"));
    let alive = tokio::time::timeout(
        Duration::from_secs(20),
        wait_alive(&watcher, "fleet/robots/bot1/alive"),
    )
    .await;
    assert!(alive.is_ok(), "bot1's agent: {}", show_logs(dir.path()));
    let driven = fleet_tests::drive_one_run(&bridge, "bot1", 0.0).await;
    assert!(driven, "the agent subscribes: {}", show_logs(dir.path()));

    // bot2, an insider gone rogue: a client of the aggregator, with no rules of its own.
    let mut rogue = member_config(&certs, port, "bot2", "another-secret");
    rogue.insert_json5("mode", r#""client""#).unwrap();
    rogue
        .insert_json5("access_control/enabled", "false")
        .unwrap();
    let bot2 = open_client(rogue).await;
    wait_alive(&bot2, "fleet/aggregators/secure/alive").await;
    let forged_stats = FleetStats::from_reports(
        &StatsFilter::default(),
        &[run_report("bot9", "forged-stats", "apf", 1.0)],
    );
    let forged_json = serde_json::to_vec(&forged_stats).unwrap();
    let _answer = bot2
        .declare_queryable("fleet/stats")
        .callback(move |q| {
            let json = forged_json.clone();
            tokio::spawn(async move {
                let _ = q
                    .reply("fleet/stats", json)
                    .attachment(b"impostor".to_vec())
                    .await;
            });
        })
        .await
        .unwrap();
    let _token = bot2
        .liveliness()
        .declare_token("fleet/aggregators/impostor/alive")
        .await
        .unwrap();
    let as_bot1 = run_report("bot1", "forged-1", "dwa", 1.0);
    put_report(&bot2, &as_bot1).await;
    let ack = fleet_proto::report::Ack {
        robot: "bot1".into(),
        run_id: "forged-1".into(),
        aggregator: "secure".into(),
    };
    fleet_tests::put(
        &bot2,
        "fleet/robots/bot1/runs/forged-1/ack",
        serde_json::to_vec(&ack).unwrap(),
    )
    .await;
    // Last, on the same link: bot2's own report, which gets in. A bare session has no spool to
    // offer it again, so the test puts it again until it is counted (a loaded machine can
    // lose a new client's first put on the router; the aggregator counts a run once).
    let own = run_report("bot2", "own-1", "apf", 12.0);
    let both = |s: &serde_json::Value| s["runs"] == 2 && s["acknowledged"] == 2;
    let mut s = serde_json::Value::Null;
    for _ in 0..6 {
        put_report(&bot2, &own).await;
        s = wait_status(&watcher, "secure", Duration::from_secs(10), both).await;
        if both(&s) {
            break;
        }
    }
    assert_eq!(
        (s["runs"].as_u64(), s["acknowledged"].as_u64()),
        (Some(2), Some(2)),
        "bot1's run and bot2's own: {s}\n{}",
        show_logs(dir.path())
    );
    // Anything bot2 sent went before its own report, on the same link: give it time to be
    // routed all the same.
    tokio::time::sleep(Duration::from_secs(1)).await;

    // The collected runs: bot1's real one and bot2's own, not the one in bot1's name.
    let collected: BTreeSet<(String, String)> = fleet_tests::collected_runs(&watcher)
        .await
        .into_iter()
        .collect();
    let robots: BTreeSet<&str> = collected.iter().map(|(robot, _)| robot.as_str()).collect();
    assert_eq!(robots, BTreeSet::from(["bot1", "bot2"]), "{collected:?}");
    assert!(
        !collected.contains(&("bot1".to_owned(), "forged-1".to_owned())),
        "bot2 published as bot1: {collected:?}"
    );
    let bot1_run = collected
        .iter()
        .find(|(robot, _)| robot == "bot1")
        .map(|(_, id)| id.clone())
        .unwrap();
    // bot1 heard the aggregator's acknowledgement of its run, and no other.
    let heard: Vec<String> = acks.drain().collect();
    assert!(
        heard
            .iter()
            .all(|k| *k == format!("fleet/robots/bot1/runs/{bot1_run}/ack")),
        "bot2 acknowledged for bot1: {heard:?}"
    );
    assert!(!heard.is_empty(), "the real acknowledgement arrives");
    // The only aggregator there is.
    let replies = watcher
        .liveliness()
        .get("fleet/aggregators/*/alive")
        .timeout(Duration::from_secs(1))
        .await
        .unwrap();
    let mut tokens = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            tokens.push(sample.key_expr().to_string());
        }
    }
    assert_eq!(tokens, ["fleet/aggregators/secure/alive"]);
    // The statistics command, as bot1: one answer, the aggregator's, naming it.
    let (served, stderr) = secure_stats(dir.path(), port);
    assert!(stderr.contains("answered by aggregator secure"), "{stderr}");
    assert_eq!(served.runs, 2, "{stderr}");
    let planners: BTreeSet<&str> = served.planners.iter().map(|p| p.planner.as_str()).collect();
    assert_eq!(planners, BTreeSet::from(["apf", "dwa"]));
}

/// A client session: a client connects once, so it tries again until the aggregator listens
/// (for 20 s).
async fn open_client(config: zenoh::Config) -> zenoh::Session {
    for _ in 0..40 {
        if let Ok(session) = zenoh::open(config.clone()).await {
            return session;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    panic!("the client never connected");
}

/// A fleet across sites connects through Zenoh routers, everything else in client mode (the
/// README's deployment): a router (opened here in-process, as `zenohd` would run), an
/// aggregator process and robots as clients; reports get in, are acknowledged, and the
/// `stats` command reads them through the router.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn in_client_mode_through_a_router_reports_arrive_and_statistics_come_back() {
    let dir = tempfile::tempdir().unwrap();
    let router_port = free_port();
    let mut router = loopback(Some(router_port), &[]);
    router.insert_json5("mode", r#""router""#).unwrap();
    let _router = zenoh::open(router).await.unwrap();
    let router_endpoint = format!("tcp/127.0.0.1:{router_port}");
    let client_mode = ["--mode", "client", "--connect", &router_endpoint];

    let mut cmd = Command::new(bin("fleet-aggregator"));
    cmd.args(["run", "--name", "central", "--resync", "3600"])
        .args(client_mode)
        .arg("--archive")
        .arg(dir.path().join("archive"));
    let _agg = Proc::spawn("central", &mut cmd, &dir.path().join("central.log"));

    let mut robot_config = loopback(None, &[router_port]);
    robot_config.insert_json5("mode", r#""client""#).unwrap();
    let robot = zenoh::open(robot_config).await.unwrap();
    wait_alive(&robot, "fleet/aggregators/central/alive").await;
    let (_sub, acks) = acknowledgements(&robot).await;
    let reports = [
        run_report("bot1", "c-1", "dwa", 11.0),
        run_report("bot2", "c-2", "apf", 13.0),
    ];
    for r in &reports {
        put_report(&robot, r).await;
    }
    let mut acked = BTreeSet::new();
    while acked.len() < 2 {
        match tokio::time::timeout(Duration::from_secs(20), acks.recv_async()).await {
            Ok(Ok(key)) => acked.insert(key),
            _ => break,
        };
    }
    assert_eq!(acked.len(), 2, "{}", show_logs(dir.path()));

    let (served, stderr) = stats_command(&client_mode, dir.path());
    let served = served.unwrap_or_else(|e| panic!("{e}\n{stderr}"));
    assert_close(
        &served,
        &FleetStats::from_reports(&StatsFilter::default(), &reports),
    );
}
