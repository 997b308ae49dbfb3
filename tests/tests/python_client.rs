//! The Python client (`clients/python/`) against the Rust side: its decoder on every kind
//! of message (a second implementation of the wire format), and its Zenoh subscriber
//! (eclipse-zenoh) on a live vehicle over loopback.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::{build_all, Estimate, SensorFrame, Uncertain};
use airdata::health::monitor::{FailReason, HealthState, PitotVerdict};
use airdata::sim::SimOptions;
use airdata::wire;
use onboard::node::{run_node, NodeConfig, Source, SourceSpec};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

fn client_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../clients/python")
}

/// A float as the Python client writes it (JSON has no NaN).
fn num(x: f64) -> Value {
    if x.is_nan() {
        json!("nan")
    } else if x.is_infinite() {
        json!(if x > 0.0 { "inf" } else { "-inf" })
    } else {
        json!(x)
    }
}

fn unc(u: &Uncertain) -> Value {
    json!({"value": num(u.value), "sigma": num(u.sigma)})
}

/// What the Python decoder must give for a frame the Rust decoder read.
fn frame_json(f: &SensorFrame) -> Value {
    let v3 = |v: &nalgebra::Vector3<f64>| json!([num(v[0]), num(v[1]), num(v[2])]);
    json!({
        "t_s": num(f.t_s),
        "acc_body_mps2": v3(&f.acc_body_mps2),
        "gyro_body_radps": v3(&f.gyro_body_radps),
        "euler_rad": f.euler_rad.map(num),
        "alt_m": num(f.alt_m),
        "gnss_vel_ned_mps": f.gnss_vel_ned_mps.as_ref().map(v3),
        "pitot_mps": f.pitot_mps.map(num),
        "controls": f.controls.map(|c| json!({
            "aileron_rad": num(c.aileron_rad), "elevator_rad": num(c.elevator_rad),
            "rudder_rad": num(c.rudder_rad), "throttle": num(c.throttle)})),
    })
}

/// What the Python decoder must give for an estimate the Rust decoder read.
fn estimate_json(name: &str, e: &Estimate) -> Value {
    let c = &e.coefficients;
    let r = &e.rejected;
    json!({
        "estimator": name,
        "health": serde_json::to_value(e.health).unwrap(),
        "epoch": e.epoch,
        "epoch_start_t_s": num(e.epoch_start_t_s),
        "t_s": num(e.t_s),
        "wind_steady_ned_mps": e.wind_steady_ned_mps.iter().map(unc).collect::<Vec<_>>(),
        "wind_turb_ned_mps": e.wind_turb_ned_mps.iter().map(unc).collect::<Vec<_>>(),
        "airspeed_mps": unc(&e.airspeed_mps),
        "alpha_rad": unc(&e.alpha_rad),
        "alpha_kinematic_rad": num(e.alpha_kinematic_rad),
        "beta_rad": unc(&e.beta_rad),
        "coefficients": {
            "c_l0": c.c_l0.as_ref().map(unc), "c_lalpha": c.c_lalpha.as_ref().map(unc),
            "gamma": c.gamma.as_ref().map(unc), "c_ybeta": c.c_ybeta.as_ref().map(unc)},
        "rejected": {"non_finite": r.non_finite, "out_of_range": r.out_of_range,
            "time_backwards": r.time_backwards, "gated": r.gated},
        "sources": e.sources.map(|s| serde_json::to_value(s).unwrap()),
        "pitot": e.pitot.map(|p| json!({
            "state": p.state.name(),
            "reason": p.reason.map(|r| r.name()),
            "failed_at_s": p.failed_at_s,
        })),
    })
}

fn sim(duration_s: f64, seed: u64) -> Source {
    Source::open(&SourceSpec::Sim {
        scenario: "wenz2016".into(),
        options: SimOptions {
            duration_s: Some(duration_s),
            seed: Some(seed),
            ..Default::default()
        },
    })
    .unwrap()
}

/// Frames of a simulated flight and the estimates of every estimator on them, encoded.
fn messages(duration_s: f64) -> Vec<Vec<u8>> {
    let source = sim(duration_s, 8);
    let (mut ests, _) = build_all(&source.info, source.channels.controls);
    let mut out = Vec::new();
    for (k, f) in source.frames.enumerate() {
        let f = wire::quantize_frame(&f.unwrap());
        let mut bare = f;
        if k % 3 == 0 {
            bare.gnss_vel_ned_mps = None;
            bare.pitot_mps = None;
            bare.controls = None;
        }
        out.push(wire::encode_frame(&bare));
        for est in ests.iter_mut() {
            let e = est.step(&f);
            if k % 25 == 0 {
                out.push(wire::encode_estimate(est.name(), &e).unwrap());
            }
        }
    }
    out
}

#[test]
fn the_python_decoder_reads_every_message_as_the_rust_one_does() {
    let mut msgs = messages(30.0);
    // version-1 messages are still read (a version-1 estimate has no sources)
    let old: Vec<Vec<u8>> = msgs[..40].to_vec();
    for mut m in old {
        m[0] = 1;
        if wire::decode_frame(&m).is_ok() || wire::decode_estimate(&m).is_ok() {
            msgs.push(m);
        }
    }
    // and the errors: a short frame, an unknown version, trailing bytes, a bad source code
    let good = msgs[1].clone();
    msgs.push(good[..good.len() - 1].to_vec());
    let mut v3 = good.clone();
    v3[0] = wire::WIRE_VERSION + 1;
    msgs.push(v3);
    let mut long = good;
    long.push(0);
    msgs.push(long);
    let recommended = msgs
        .iter()
        .find(|m| matches!(wire::decode_estimate(m), Ok((_, e)) if e.sources.is_some()))
        .cloned()
        .expect("a recommended estimate with its sources");
    // a failed pitot (the flight above never fails it)
    let (_, mut failed) = wire::decode_estimate(&recommended).unwrap();
    failed.pitot = Some(PitotVerdict {
        state: HealthState::Failed,
        reason: Some(FailReason::Stuck),
        failed_at_s: Some(17.25),
    });
    msgs.push(wire::encode_estimate("recommended", &failed).unwrap());
    // the wind's source code is the byte before the pitot health (10 bytes)
    let mut bad_source = recommended;
    let at = bad_source.len() - 11;
    bad_source[at] = 200;
    msgs.push(bad_source);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("messages.bin");
    let mut bytes = Vec::new();
    for m in &msgs {
        bytes.extend((m.len() as u32).to_le_bytes());
        bytes.extend(m);
    }
    std::fs::write(&file, bytes).unwrap();
    let out = Command::new("python3")
        .arg(client_dir().join("airdata_wire.py"))
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), msgs.len());
    let (mut frames, mut estimates, mut errors, mut with_sources) = (0, 0, 0, 0);
    for (m, line) in msgs.iter().zip(&lines) {
        let expected = match (wire::decode_frame(m), wire::decode_estimate(m)) {
            (Ok(f), _) => {
                frames += 1;
                json!({"kind": "frame", "value": frame_json(&f)})
            }
            (_, Ok((name, e))) => {
                estimates += 1;
                with_sources += e.sources.is_some() as usize;
                json!({"kind": "estimate", "value": estimate_json(name, &e)})
            }
            _ => {
                errors += 1;
                assert_eq!(line["kind"], "error", "{line}");
                continue;
            }
        };
        assert_eq!(line, &expected);
    }
    assert_eq!(errors, 4);
    assert!(
        frames > 2000 && estimates > 500 && with_sources > 50,
        "{frames} frames, {estimates} estimates, {with_sources} with sources"
    );
}

/// The Python subscriber's output lines, read on a thread (std's process has no async).
fn spawn_subscriber(
    endpoint: &str,
    vehicle: &str,
    frames: usize,
) -> (std::process::Child, std::sync::mpsc::Receiver<Value>) {
    let mut child = Command::new("python3")
        .current_dir(client_dir())
        .args(["subscribe.py", "--connect", endpoint, "--vehicle", vehicle])
        .args(["--frames", &frames.to_string(), "--timeout-s", "60"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            let v: Value = serde_json::from_str(&line)
                .unwrap_or_else(|e| json!({"bad_line": line, "error": e.to_string()}));
            if tx.send(v).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_subscriber_follows_a_live_vehicle() {
    let (node, ep) = airdata_e2e::loopback::hub().await;
    let v = "py-1";
    let (mut child, rx) = spawn_subscriber(&ep, v, 300);
    let ready = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the Python client started");
    assert_eq!(ready["ready"], true, "{ready}");
    // the subscriber's declaration reaches the node
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let mut cfg = NodeConfig::new(v);
    cfg.speed = 20.0;
    let report = run_node(&node, sim(30.0, 5), cfg, std::future::pending())
        .await
        .unwrap();
    assert!(report.frames_published >= 1000);
    let mut lines = Vec::new();
    while let Ok(l) = rx.recv_timeout(Duration::from_secs(60)) {
        let done = l.get("summary").is_some();
        lines.push(l);
        if done {
            break;
        }
    }
    let _ = child.wait();
    let summary = &lines.last().unwrap()["summary"];
    assert_eq!(summary["frame"], 300, "{summary}");
    assert_eq!(summary["error"], 0, "{summary}");
    // each frame is one the vehicle flew, as the Rust decoder sees it; a GNSS or pitot
    // sample of a frame that was not published (raw decimation) rides on the next one
    let source = sim(30.0, 5);
    let flown: Vec<Value> = source
        .frames
        .map(|f| frame_json(&wire::quantize_frame(&f.unwrap())))
        .collect();
    let index: BTreeMap<u64, usize> = flown
        .iter()
        .enumerate()
        .map(|(i, f)| (f["t_s"].as_f64().unwrap().to_bits(), i))
        .collect();
    let frames: Vec<&Value> = lines.iter().filter(|l| l["kind"] == "frame").collect();
    assert_eq!(frames.len(), 300);
    for f in &frames {
        assert_eq!(f["key"], format!("airdata/{v}/sensors"));
        let got = &f["value"];
        let t = got["t_s"].as_f64().unwrap();
        let i = index[&t.to_bits()];
        for (k, value) in got.as_object().unwrap() {
            let sparse = k == "gnss_vel_ned_mps" || k == "pitot_mps";
            let ok = match sparse {
                false => value == &flown[i][k],
                true => value.is_null() || (i.saturating_sub(2)..=i).any(|j| value == &flown[j][k]),
            };
            assert!(ok, "frame at {t} s, {k}: {value} against {}", flown[i][k]);
        }
    }
    let estimates = lines.iter().filter(|l| l["kind"] == "estimate").count();
    assert!(estimates > 20, "{estimates} estimates");
}
