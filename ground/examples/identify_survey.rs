//! The README's table of `ground diagnose --reference-log`: for each test-bed airframe, the
//! model identified from its calm identification flight (`tests/testbed/flights_sysid/`),
//! then every other flight of that airframe diagnosed against it.
//! `cargo run --release -p ground --example identify_survey`
#![allow(clippy::unwrap_used, clippy::expect_used)]
use ground::diagnose_cmd::{run_diagnose, DiagnoseArgs};
use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/testbed");
    let out = tempfile::tempdir().unwrap();
    println!("| reference | flight | hidden | named (value) |\n|---|---|---|---|");
    for airframe in ["rascal", "talon"] {
        let reference = root.join(format!("flights_sysid/{airframe}_sysid_calm.csv.gz"));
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
                    let rivals: Vec<&str> = e.rivals.iter().map(|x| x.id.as_str()).collect();
                    if rivals.is_empty() {
                        format!("{} {:.4}", e.id, e.value)
                    } else {
                        format!("{} {:.4} (rivals: {})", e.id, e.value, rivals.join(", "))
                    }
                })
                .collect();
            println!(
                "| {airframe}_sysid_calm | {name} | {hidden} | {} |",
                if named.is_empty() {
                    "nothing".to_string()
                } else {
                    named.join("; ")
                }
            );
            eprintln!("{name}: {:.1} s", t.elapsed().as_secs_f64());
        }
    }
}
