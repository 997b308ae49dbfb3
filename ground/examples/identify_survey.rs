//! The README's table of `ground diagnose --reference-log`: for each test-bed airframe, the
//! model identified from its calm identification flight (`tests/testbed/flights_sysid/`),
//! then every other flight of that airframe diagnosed against it. The last column is the
//! truth of what else differs from the reference: each test-bed flight draws its own
//! accelerometer biases (the logs' `truth_acc_bias_mps2`), which the identified model
//! absorbed from the reference flight.
//! `cargo run --release -p ground --example identify_survey`
#![allow(clippy::unwrap_used, clippy::expect_used)]
use airdata::flightlog::FlightLogReader;
use ground::diagnose_cmd::{run_diagnose, DiagnoseArgs};
use std::path::{Path, PathBuf};

/// The flight's accelerometer biases from its truth metadata, m/s^2.
fn acc_bias(log: &Path) -> [f64; 3] {
    let r = FlightLogReader::open(log).unwrap();
    let v = r.metadata().other_value("truth_acc_bias_mps2").unwrap();
    let b: Vec<f64> = v.split_whitespace().map(|x| x.parse().unwrap()).collect();
    [b[0], b[1], b[2]]
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/testbed");
    let out = tempfile::tempdir().unwrap();
    println!("| reference | flight | hidden | named (value) | accelerometer bias minus the reference's (truth, m/s^2) |\n|---|---|---|---|---|");
    for airframe in ["rascal", "talon"] {
        let reference = root.join(format!("flights_sysid/{airframe}_sysid_calm.csv.gz"));
        let ref_bias = acc_bias(&reference);
        let mut flights: Vec<PathBuf> = ["flights", "flights_sysid"]
            .iter()
            .flat_map(|d| std::fs::read_dir(root.join(d)).unwrap())
            .map(|e| e.unwrap().path())
            .filter(|p| {
                let n = p.file_name().unwrap().to_string_lossy().to_string();
                n.starts_with(airframe) && n.ends_with(".csv.gz") && !n.contains("sysid")
            })
            .collect();
        flights.sort();
        for log in flights {
            let name = log
                .file_name()
                .unwrap()
                .to_string_lossy()
                .replace(".csv.gz", "");
            let hidden = if name.contains("pitot_low8") {
                "pitot_scale 0.92"
            } else if name.contains("pitot_high6") {
                "pitot_scale 1.06"
            } else if name.contains("light") {
                "mass_scale 0.897"
            } else {
                "none"
            };
            let t = std::time::Instant::now();
            let r = run_diagnose(&DiagnoseArgs {
                log: log.clone(),
                aircraft: None,
                reference_log: Some(reference.clone()),
                out: out.path().join(&name),
                format: ground::eval_cmd::Format::Json,
                max_effects: 3,
                segment_s: 30.0,
                only: Vec::new(),
                surface_throws: None,
            })
            .unwrap();
            let named: Vec<String> = r
                .diagnosis
                .effects
                .iter()
                .map(|e| {
                    let rivals: Vec<String> = e
                        .rivals
                        .iter()
                        .map(|x| format!("{} {:.4}", x.id, x.value))
                        .collect();
                    if rivals.is_empty() {
                        format!("{} {:.4}", e.id, e.value)
                    } else {
                        format!("{} {:.4} (rivals: {})", e.id, e.value, rivals.join(", "))
                    }
                })
                .collect();
            let b = acc_bias(&log);
            println!(
                "| {airframe}_sysid_calm | {name} | {hidden} | {} | {:+.3} {:+.3} {:+.3} |",
                if named.is_empty() {
                    "nothing".to_string()
                } else {
                    named.join("; ")
                },
                b[0] - ref_bias[0],
                b[1] - ref_bias[1],
                b[2] - ref_bias[2]
            );
            eprintln!("{name}: {:.1} s", t.elapsed().as_secs_f64());
        }
    }
}
