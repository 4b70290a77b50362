//! Names from flags (`--robot`, `--planner`, `--map-name`) with control characters are refused
//! by the real program with a clear error, before it connects or reads anything, and the error
//! shows them escaped, never raw.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `fleet-agent` with `args`, killed if it has not ended within 30 s (an agent that took the
/// name would run until stopped): its exit status and stderr.
fn agent(args: &[&str]) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleet-agent"))
        .args(args)
        .current_dir(dir.path())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("fleet-agent starts");
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    use std::io::Read;
    let _ = child.stderr.take().unwrap().read_to_string(&mut err);
    (status.map(|s| s.code().unwrap_or(-1)), err)
}

#[test]
fn control_characters_in_names_from_flags_are_refused() {
    let bad = "bot\u{1b}]0;x\u{7}";
    let cases: [Vec<&str>; 4] = [
        vec![
            "run",
            "--robot",
            bad,
            "--planner",
            "dwa",
            "--listen",
            "tcp/127.0.0.1:0",
        ],
        vec![
            "run",
            "--robot",
            "bot1",
            "--planner",
            bad,
            "--listen",
            "tcp/127.0.0.1:0",
        ],
        vec!["replay", "no-such.mcap", "--planner", bad],
        vec!["replay", "no-such.mcap", "--map-name", bad],
    ];
    for args in cases {
        let (status, stderr) = agent(&args);
        assert!(
            status.is_some_and(|c| c != 0),
            "{args:?}: refused, not run: {status:?} {stderr}"
        );
        assert!(stderr.contains("control character"), "{args:?}: {stderr}");
        assert!(
            !stderr.contains('\u{1b}') && !stderr.contains('\u{7}'),
            "{args:?}: shown escaped: {stderr:?}"
        );
    }
}
