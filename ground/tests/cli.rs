//! The `ground` binary as a user runs it: with logging turned up, stdout carries only the
//! command's output (JSON that parses) and the log lines go to stderr.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::flightlog::FlightLogWriter;
use airdata::sim::{Scenario, SimOptions, Simulation};
use std::path::Path;
use std::process::{Command, Output};

fn write_sim_log(path: &Path, duration_s: f64) {
    let sc = Scenario::load("wenz2016").unwrap();
    let options = SimOptions {
        seed: Some(4),
        duration_s: Some(duration_s),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap();
    let (meta, cols) = (sim.metadata(), sim.columns());
    let mut w = FlightLogWriter::new(std::fs::File::create(path).unwrap(), &meta, cols).unwrap();
    for r in sim {
        w.write_row(&r).unwrap();
    }
    w.finish().unwrap();
}

fn ground(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_ground"))
        .args(args)
        // every log line the commands have, down to debug
        .env("RUST_LOG", "debug,zenoh=warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "ground {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn json_stdout(out: &Output, what: &str) -> serde_json::Value {
    let stdout = String::from_utf8(out.stdout.clone()).unwrap();
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("{what}: stdout is not JSON ({e}): {stdout:.400}"))
}

#[test]
fn json_output_parses_with_logging_on() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("flight.csv");
    write_sim_log(&log, 90.0);
    let log_s = log.to_str().unwrap();

    let eval = ground(&["eval", "--log", log_s, "--format", "json"]);
    let e = json_stdout(&eval, "eval");
    assert!(e.is_object(), "{e}");

    let out = dir.path().join("diag");
    let diag = ground(&[
        "diagnose",
        "--log",
        log_s,
        "--aircraft",
        "x8",
        "--out",
        out.to_str().unwrap(),
        "--format",
        "json",
        "--max-effects",
        "1",
    ]);
    let d = json_stdout(&diag, "diagnose");
    assert!(d["effects"].is_array() && d["notes"].is_array(), "{d:.300}");
    // diagnose logs its progress: the lines are there, on stderr
    assert!(
        !diag.stderr.is_empty(),
        "diagnose: with RUST_LOG=debug the log lines must be on stderr"
    );
}

/// `ground demo` recording into `dir`, once its recording has started; its log lines.
#[cfg(unix)]
fn recording_demo(
    dir: &std::path::Path,
) -> (
    std::process::Child,
    std::sync::mpsc::Receiver<String>,
    Vec<String>,
) {
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_ground"))
        .args(["demo", "--vehicles", "1", "--duration-s", "120", "--http"])
        .arg("127.0.0.1:0")
        .arg("--record")
        .arg(dir)
        .env("RUST_LOG", "info,zenoh=warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let started = std::time::Instant::now();
    let mut log = Vec::new();
    while !log.iter().any(|l: &String| l.contains("recording started")) {
        assert!(started.elapsed().as_secs() < 60, "no recording: {log:?}");
        if let Ok(l) = rx.recv_timeout(std::time::Duration::from_millis(100)) {
            log.push(l);
        }
    }
    (child, rx, log)
}

#[cfg(unix)]
fn kill(child: &std::process::Child, signal: &str) {
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args([signal, &pid])
        .status()
        .unwrap()
        .success());
}

fn recordings(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

/// SIGTERM (what `systemctl stop`, `docker stop` and `kill` send) stops `ground demo` as
/// Ctrl-C does: it exits cleanly and every recording is closed, compacted and complete
/// (footer and all, what `rerun rrd verify` asks).
#[cfg(unix)]
#[test]
fn sigterm_stops_cleanly_and_closes_the_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, rx, mut log) = recording_demo(dir.path());
    std::thread::sleep(std::time::Duration::from_secs(3));
    kill(&child, "-TERM");
    let stopping = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            stopping.elapsed().as_secs() < 30,
            "still running 30 s after SIGTERM"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    log.extend(rx.try_iter());
    assert!(status.success(), "{status}: {log:?}");
    assert!(log.iter().any(|l| l.contains("SIGTERM")), "{log:?}");
    assert!(
        log.iter().any(|l| l.contains("recording closed")),
        "{log:?}"
    );
    assert!(
        log.iter().any(|l| l.contains("recording compacted")),
        "{log:?}"
    );
    let files = recordings(dir.path());
    assert!(!files.is_empty());
    for f in &files {
        assert_eq!(f.extension().and_then(|e| e.to_str()), Some("rrd"), "{f:?}");
        assert!(ground::record::verify(f).unwrap().complete(), "{f:?}");
        let s = ground::record::summarize(f).unwrap();
        assert!(
            s.rows["/sensors/accel_body_mps2"] > 100,
            "{f:?}: {:?}",
            s.rows
        );
    }
}

/// SIGKILL mid-flight leaves a recording without its footer; `ground repair` on the folder
/// (and `ground serve` or `demo` at start) makes it complete again with all but at most the
/// last second or so of flight.
#[cfg(unix)]
#[test]
fn a_recording_killed_mid_flight_is_repaired_with_all_but_the_last_second() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, _rx, _log) = recording_demo(dir.path());
    let started = std::time::Instant::now();
    std::thread::sleep(std::time::Duration::from_secs(4));
    kill(&child, "-KILL");
    let flown_s = started.elapsed().as_secs_f64();
    child.wait().unwrap();
    let files = recordings(dir.path());
    let rrd = files
        .iter()
        .find(|f| f.extension().and_then(|e| e.to_str()) == Some("rrd"))
        .unwrap()
        .clone();
    assert!(files.contains(&rrd.with_extension("rrd.open")), "{files:?}");
    assert!(!ground::record::verify(&rrd).unwrap().footer);
    let out = Command::new(env!("CARGO_BIN_EXE_ground"))
        .arg("repair")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let line: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(line["had_footer"], false, "{line}");
    assert_eq!(
        recordings(dir.path()),
        vec![rrd.clone()],
        "the marker is gone"
    );
    assert!(ground::record::verify(&rrd).unwrap().complete());
    // raw frames at 50 Hz: all but the last 1.5 s (batching, the flight's start)
    let rows = ground::record::summarize(&rrd).unwrap().rows["/sensors/accel_body_mps2"];
    let expected = 50.0 * (flown_s - 1.5);
    eprintln!("repaired: {rows} raw frames after {flown_s:.1} s of recording");
    assert!(rows as f64 >= expected, "{rows} rows after {flown_s:.1} s");
}

/// A log's metadata may name a built-in aircraft only: one naming a file is refused before
/// the file is read (a log must not make the tool read, and echo, a file of its choosing).
#[test]
fn a_log_naming_an_aircraft_file_is_refused_without_reading_it() {
    let dir = tempfile::tempdir().unwrap();
    let secret = dir.path().join("secret.toml");
    std::fs::write(&secret, "name = \"top secret content\"\n").unwrap();
    let log = dir.path().join("f.csv");
    let sc = Scenario::load("wenz2016").unwrap();
    let options = SimOptions {
        duration_s: Some(5.0),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap();
    let mut meta = sim.metadata();
    meta.aircraft = Some(secret.to_string_lossy().into_owned());
    let cols = sim.columns();
    let mut w = FlightLogWriter::new(std::fs::File::create(&log).unwrap(), &meta, cols).unwrap();
    for r in sim {
        w.write_row(&r).unwrap();
    }
    w.finish().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_ground"))
        .args(["diagnose", "--log"])
        .arg(&log)
        .arg("--out")
        .arg(dir.path().join("d"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("not a built-in one"), "{stderr}");
    assert!(!stderr.contains("top secret"), "{stderr}");
}

/// A real PX4 ULog and ArduPilot DataFlash log (the reference material), converted to CSV
/// v1: the CSV gives the same estimates as the original, and `log-info` names the format.
#[test]
fn autopilot_logs_convert_to_csv_that_evaluates_the_same() {
    let logs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/logs");
    let dir = tempfile::tempdir().unwrap();
    // (the DataFlash sample is cut at 64 KB: 45 IMU messages)
    for (name, format, min_rows) in [
        ("px4_cubeorange_vtol_ground.ulg", "PX4 ULog", 1000),
        ("ardupilot_plane_sample.bin", "ArduPilot DataFlash", 40),
    ] {
        let src = logs.join(name);
        let src = src.to_str().unwrap();
        let csv = dir.path().join(format!("{name}.csv"));
        let csv = csv.to_str().unwrap();
        let c = json_stdout(&ground(&["convert", "--log", src, "--out", csv]), "convert");
        assert_eq!(c["format"], format);
        assert!(c["rows"].as_u64().unwrap() >= min_rows, "{c}");
        let info = String::from_utf8(ground(&["log-info", "--log", src]).stdout).unwrap();
        assert!(info.contains(&format!("format {format}")), "{info}");
        let a = json_stdout(&ground(&["eval", "--log", src, "--format", "json"]), "eval");
        let b = json_stdout(
            &ground(&["eval", "--log", csv, "--format", "json"]),
            "eval csv",
        );
        assert!(a["estimators"].is_object(), "{a}");
        assert_eq!(a["estimators"], b["estimators"], "{name}");
    }
    // the input is never overwritten
    let src = logs.join("ardupilot_plane_sample.bin");
    let out = Command::new(env!("CARGO_BIN_EXE_ground"))
        .args([
            "convert",
            "--log",
            src.to_str().unwrap(),
            "--out",
            src.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
}
