//! Fuzz-style property tests (stable toolchain, proptest) of what reads outside input: the
//! wire decoder, the flight-log reader, the PX4 ULog and ArduPilot DataFlash readers (on
//! mutations of the real logs of the reference material) and the aircraft loader. Each gets arbitrary bytes
//! and mutations of valid input (bit flips, cuts, inserted junk, extreme numbers) and must
//! never panic nor hang; what it accepts must satisfy its contract (a decoded frame
//! re-encodes to as many bytes and the same values, rows have finite required values and increasing time, an
//! aircraft has positive mass and geometry). Bounded: 1024 to 4096 cases each, under a second in all.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::aircraft::Aircraft;
use airdata::aplog::{self, ardupilot, px4, MapOptions, SurfaceThrows};

/// The reference wind kept and the surfaces mapped: every path of the mapping taken.
const MAP: MapOptions = MapOptions {
    keep_ref_wind: true,
    surface_throws: Some(SurfaceThrows {
        aileron_rad: 0.35,
        elevator_rad: 0.44,
        rudder_rad: 0.44,
    }),
};
use airdata::estimators::SensorFrame;
use airdata::flightlog::{ColumnSet, FlightLogReader, FlightLogWriter, ReaderOptions, Row};
use airdata::sim::{Scenario, SimOptions, Simulation};
use airdata::wire;
use proptest::prelude::*;
use std::sync::OnceLock;

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        max_shrink_iters: 200,
        // (a failure prints its input; no regression files beside the sources)
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A frame the decoder accepted is what its bytes say: its encoding has the same length (no
/// byte ignored) and decodes to the same values (no value "fixed"; a NaN stays a NaN, though
/// its payload bits may not survive the f32/f64 round trip).
fn same_as_its_bytes(f: &SensorFrame, bytes: &[u8]) -> Result<(), TestCaseError> {
    let again = wire::encode_frame(f);
    prop_assert_eq!(again.len(), bytes.len());
    let f2 = wire::decode_frame(&again).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(format!("{f:?}"), format!("{f2:?}"));
    Ok(())
}

/// A short simulated flight and its log (the valid input the mutations start from).
fn flight() -> &'static (Vec<Row>, Vec<u8>) {
    static F: OnceLock<(Vec<Row>, Vec<u8>)> = OnceLock::new();
    F.get_or_init(|| {
        let scenario = Scenario::load("borup2016").unwrap();
        let options = SimOptions {
            duration_s: Some(2.0),
            seed: Some(5),
            ..Default::default()
        };
        let sim = Simulation::new(&scenario, &options).unwrap();
        let meta = sim.metadata();
        let rows: Vec<Row> = sim.collect();
        let mut w = FlightLogWriter::new(Vec::new(), &meta, ColumnSet::all()).unwrap();
        for r in &rows {
            w.write_row(r).unwrap();
        }
        (rows, w.finish().unwrap())
    })
}

/// A mutation of `base`: flips, cuts, insertions and replacements at chosen places.
#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Cut(usize, usize),
    Insert(usize, Vec<u8>),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let junk = prop_oneof![
        proptest::collection::vec(any::<u8>(), 1..16),
        Just(b"1e308".to_vec()),
        Just(b"-1e309".to_vec()),
        Just(b"NaN".to_vec()),
        Just(b"inf".to_vec()),
        Just(b"\"".to_vec()),
        Just(b",,,,".to_vec()),
        Just(b"\n\"\"\n\"\"\n".to_vec()),
        Just(b"\n# aircraft = /etc/passwd\n".to_vec()),
        Just("\u{00e9}\u{fffd}".as_bytes().to_vec()),
    ];
    let edit = prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(i, b)| Edit::Flip(i, b)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Edit::Cut(i, n)),
        (any::<usize>(), junk).prop_map(|(i, j)| Edit::Insert(i, j)),
    ];
    proptest::collection::vec(edit, 1..6)
}

fn apply(base: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = base.to_vec();
    for e in edits {
        if b.is_empty() {
            break;
        }
        match e {
            Edit::Flip(i, x) => {
                let i = i % b.len();
                b[i] ^= x;
            }
            Edit::Cut(i, n) => {
                let i = i % b.len();
                let end = (i + n).min(b.len());
                b.drain(i..end);
            }
            Edit::Insert(i, j) => {
                let i = i % (b.len() + 1);
                b.splice(i..i, j.iter().copied());
            }
        }
    }
    b
}

/// Reads a log to its end or its first error; checks what it accepted.
fn read_all(bytes: &[u8]) {
    let Ok(reader) = FlightLogReader::new(bytes, "fuzz", ReaderOptions::default()) else {
        return;
    };
    let mut previous: Option<f64> = None;
    let mut n = 0usize;
    for row in reader {
        let Ok(row) = row else { break };
        n += 1;
        assert!(n <= bytes.len(), "more rows than bytes");
        assert!(row.t_s.is_finite());
        if let Some(p) = previous {
            assert!(row.t_s > p, "time {} after {p}", row.t_s);
        }
        previous = Some(row.t_s);
        let f = SensorFrame::from(&row);
        assert!(f.acc_body_mps2.iter().all(|x| x.is_finite()));
        assert!(f.gyro_body_radps.iter().all(|x| x.is_finite()));
        assert!(f.euler_rad.iter().all(|x| x.is_finite()));
    }
}

fn frame_bytes(k: usize) -> Vec<u8> {
    let rows = &flight().0;
    wire::encode_frame(&SensorFrame::from(&rows[k % rows.len()]))
}

proptest! {
    #![proptest_config(config(4096))]

    #[test]
    fn the_wire_decoder_takes_any_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
        if let Ok(f) = wire::decode_frame(&bytes) {
            same_as_its_bytes(&f, &bytes)?;
        }
        let _ = wire::decode_estimate(&bytes);
    }

    #[test]
    fn mutated_frames_decode_to_what_they_encode_or_fail(k in 0usize..200, e in edits()) {
        let bytes = apply(&frame_bytes(k), &e);
        if let Ok(f) = wire::decode_frame(&bytes) {
            same_as_its_bytes(&f, &bytes)?;
        }
    }
}

proptest! {
    #![proptest_config(config(1024))]

    #[test]
    fn the_log_reader_takes_mutated_logs(e in edits()) {
        read_all(&apply(&flight().1, &e));
    }

    #[test]
    fn the_log_reader_takes_any_bytes_after_a_header(
        junk in proptest::collection::vec(any::<u8>(), 0..400),
    ) {
        let base = &flight().1;
        let header_end = base
            .iter()
            .enumerate()
            .filter(|(_, b)| **b == b'\n')
            .map(|(i, _)| i + 1)
            .find(|i| !base[*i..].starts_with(b"#"))
            .unwrap();
        // the header line of the columns and then junk
        let line_end = header_end + base[header_end..].iter().position(|b| *b == b'\n').unwrap() + 1;
        let mut bytes = base[..line_end].to_vec();
        bytes.extend(junk);
        read_all(&bytes);
    }

    #[test]
    fn the_aircraft_loader_takes_mutated_files(which in 0usize..3, e in edits()) {
        let text = [
            include_str!("../aircraft/x8.toml"),
            include_str!("../aircraft/aerosonde.toml"),
            include_str!("../aircraft/aerosonde_2012.toml"),
        ][which];
        let bytes = apply(text.as_bytes(), &e);
        let text = String::from_utf8_lossy(&bytes);
        if let Ok(a) = Aircraft::from_toml(&text, "fuzz") {
            prop_assert!(a.mass.mass_kg.is_finite() && a.mass.mass_kg > 0.0);
            prop_assert!(a.geometry.wing_area_m2.is_finite() && a.geometry.wing_area_m2 > 0.0);
            prop_assert!(a.geometry.wing_span_m.is_finite() && a.geometry.wing_span_m > 0.0);
        }
    }
}

#[test]
fn many_quoted_empty_lines_do_not_overflow_the_stack() {
    let base = &flight().1;
    let mut bytes = base.clone();
    for _ in 0..200_000 {
        bytes.extend_from_slice(b"\"\"\n");
    }
    read_all(&bytes);
}

#[test]
fn a_signalling_nan_anywhere_in_a_frame_decodes_to_what_it_says() {
    // the case proptest found: an f32 NaN whose payload bits do not survive f32 -> f64 -> f32
    let base = frame_bytes(3);
    for at in 0..base.len().saturating_sub(4) {
        let mut b = base.clone();
        b[at..at + 4].copy_from_slice(&0x7f80_0001u32.to_le_bytes());
        if let Ok(f) = wire::decode_frame(&b) {
            same_as_its_bytes(&f, &b).unwrap();
        }
    }
}

/// The start of a real autopilot log (definitions and the first data), read once.
fn real_log(name: &str, cell: &'static OnceLock<Vec<u8>>, max: usize) -> &'static [u8] {
    cell.get_or_init(|| {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/logs")
            .join(name);
        let mut b = std::fs::read(p).unwrap();
        b.truncate(max);
        b
    })
}

fn ulog_bytes() -> &'static [u8] {
    static CELL: OnceLock<Vec<u8>> = OnceLock::new();
    real_log("px4_cubeorange_vtol_ground.ulg", &CELL, 160 << 10)
}

fn dataflash_bytes() -> &'static [u8] {
    static CELL: OnceLock<Vec<u8>> = OnceLock::new();
    real_log("ardupilot_plane_sample.bin", &CELL, 64 << 10)
}

/// What a mapping accepted: finite required values, time increasing.
fn check_mapped(m: Result<aplog::Mapped, aplog::AplogError>) -> Result<(), TestCaseError> {
    let Ok(m) = m else { return Ok(()) };
    for w in m.rows.windows(2) {
        prop_assert!(w[1].t_s > w[0].t_s, "time {} after {}", w[1].t_s, w[0].t_s);
    }
    for r in &m.rows {
        let required = r
            .acc_body_mps2
            .iter()
            .chain(&r.gyro_body_radps)
            .chain(&r.euler_rad);
        prop_assert!(required.chain([&r.alt_m]).all(|x| x.is_finite()));
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(1024))]

    #[test]
    fn the_ulog_reader_takes_mutated_logs(e in edits()) {
        let b = apply(ulog_bytes(), &e);
        check_mapped(px4::read(&b, "fuzz", MAP))?;
    }

    #[test]
    fn the_dataflash_reader_takes_mutated_logs(e in edits()) {
        let b = apply(dataflash_bytes(), &e);
        check_mapped(ardupilot::read(&b, "fuzz", MAP))?;
    }

    #[test]
    fn the_autopilot_readers_take_any_bytes_after_a_magic(
        junk in proptest::collection::vec(any::<u8>(), 0..2000),
    ) {
        let mut u = ulog_bytes()[..16].to_vec();
        u.extend(&junk);
        check_mapped(px4::read(&u, "fuzz", MAP))?;
        let mut d = dataflash_bytes()[..89].to_vec();
        d.extend(&junk);
        check_mapped(ardupilot::read(&d, "fuzz", MAP))?;
    }
}
