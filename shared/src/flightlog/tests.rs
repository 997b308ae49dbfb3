//! The reader and writer against the format's rules: round trips, bad input named.

use super::*;

const HEADER: &str = "t_s,acc_x_mps2,acc_y_mps2,acc_z_mps2,gyro_x_radps,gyro_y_radps,gyro_z_radps,roll_rad,pitch_rad,yaw_rad,alt_m,gnss_vn_mps,gnss_ve_mps,gnss_vd_mps,pitot_mps";

fn read_all(text: &str) -> Result<Vec<Row>, LogError> {
    let r = FlightLogReader::new(text.as_bytes(), "mem.csv", ReaderOptions::default())?;
    r.collect()
}

fn file(rows: &[&str]) -> String {
    let mut s = format!("# format = {FORMAT_ID}\n# vehicle = v1\n{HEADER}\n");
    for r in rows {
        s.push_str(r);
        s.push('\n');
    }
    s
}

const GOOD: &str = "0.0,0,0,-9.81,0,0,0,0,0.05,1.0,100,10,1,0,20";
const GOOD2: &str = "0.01,0,0,-9.81,0,0,0,0,0.05,1.0,100,,,,";

fn expect_err(text: &str) -> LogError {
    match read_all(text) {
        Ok(rows) => panic!("expected an error, read {} rows", rows.len()),
        Err(e) => e,
    }
}

#[test]
fn reads_a_gzip_file_like_the_plain_one_and_names_a_corrupt_one() {
    use std::io::Write as _;
    let dir = tempfile::tempdir().unwrap();
    let text = file(&[GOOD, GOOD2]);
    let plain = dir.path().join("f.csv");
    std::fs::write(&plain, &text).unwrap();
    // the name says nothing: content decides
    let packed = dir.path().join("f.log");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(text.as_bytes()).unwrap();
    let gz = enc.finish().unwrap();
    std::fs::write(&packed, &gz).unwrap();
    let a: Vec<Row> = FlightLogReader::open(&plain)
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    let b: Vec<Row> = FlightLogReader::open(&packed)
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(a.len(), 2);
    assert_eq!(a, b);
    // a truncated gzip stream is an error naming the file, not a short log
    let cut = dir.path().join("cut.csv.gz");
    std::fs::write(&cut, &gz[..gz.len() - 12]).unwrap();
    let result: Result<Vec<Row>, LogError> = FlightLogReader::open(&cut).and_then(|r| r.collect());
    let e = result.expect_err("truncated gzip must fail");
    assert!(e.to_string().contains("cut.csv.gz"), "{e}");
}

#[test]
fn reads_good_rows_with_sparse_cells() {
    let rows = read_all(&file(&[GOOD, GOOD2])).unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0].gnss_vel_ned_mps, Some([10.0, 1.0, 0.0]));
    assert_eq!(rows[0].pitot_mps, Some(20.0));
    assert_eq!(rows[1].gnss_vel_ned_mps, None);
    assert_eq!(rows[1].pitot_mps, None);
    assert_eq!(rows[1].acc_body_mps2, [0.0, 0.0, -9.81]);
}

#[test]
fn missing_format_line() {
    let e = expect_err(&format!("{HEADER}\n{GOOD}\n"));
    assert!(matches!(e.kind, LogErrorKind::MissingFormat(_)));
    assert_eq!(e.line, Some(1));
}

#[test]
fn other_version_is_refused() {
    let e = expect_err(&format!(
        "# format = airdata-flightlog-csv/2\n{HEADER}\n{GOOD}\n"
    ));
    assert!(matches!(e.kind, LogErrorKind::UnsupportedFormat(ref v) if v.ends_with("/2")));
}

#[test]
fn missing_required_column_named() {
    let text = file(&[GOOD]).replace("alt_m,", "altitude,");
    let e = expect_err(&text);
    assert!(matches!(e.kind, LogErrorKind::MissingColumn));
    assert_eq!(e.column.as_deref(), Some("alt_m"));
    assert_eq!(e.line, Some(3));
    assert!(
        e.to_string().starts_with("mem.csv:3: column 'alt_m'"),
        "{e}"
    );
}

#[test]
fn non_numeric_cell_has_line_and_column() {
    let bad = GOOD2.replace("0.05", "abc");
    let e = expect_err(&file(&[GOOD, &bad]));
    assert!(matches!(e.kind, LogErrorKind::NonNumeric(ref t) if t == "abc"));
    assert_eq!(e.line, Some(5));
    assert_eq!(e.column.as_deref(), Some("pitch_rad"));
}

#[test]
fn nan_and_inf_in_required_column() {
    for bad in ["NaN", "inf", "-inf"] {
        let row = GOOD2.replace("-9.81", bad);
        let e = expect_err(&file(&[GOOD, &row]));
        assert!(matches!(e.kind, LogErrorKind::NonFinite(_)), "{bad}: {e}");
        assert_eq!(e.column.as_deref(), Some("acc_z_mps2"));
        assert_eq!(e.line, Some(5));
    }
}

#[test]
fn nan_in_sparse_column_is_passed_on_not_dropped() {
    let row = GOOD2.replace(",,,,", ",,,,NaN");
    let rows = read_all(&file(&[GOOD, &row])).unwrap();
    assert!(rows[1].pitot_mps.is_some_and(f64::is_nan));
}

#[test]
fn empty_required_cell() {
    let row = GOOD2.replacen(",0,0,", ",,0,", 1);
    let e = expect_err(&file(&[GOOD, &row]));
    assert!(matches!(e.kind, LogErrorKind::EmptyRequired));
    assert_eq!(e.column.as_deref(), Some("acc_x_mps2"));
}

#[test]
fn time_not_increasing() {
    for t in ["0.0", "-1"] {
        let row = GOOD2.replacen("0.01", t, 1);
        let e = expect_err(&file(&[GOOD, &row]));
        assert!(
            matches!(e.kind, LogErrorKind::TimeNotIncreasing { .. }),
            "{e}"
        );
        assert_eq!(e.line, Some(5));
        assert_eq!(e.column.as_deref(), Some("t_s"));
    }
}

#[test]
fn wrong_cell_count() {
    let e = expect_err(&file(&[GOOD, "0.01,0,0"]));
    assert!(matches!(
        e.kind,
        LogErrorKind::WrongCellCount {
            expected: 15,
            found: 3
        }
    ));
    assert_eq!(e.line, Some(5));
}

#[test]
fn partial_gnss_row() {
    let row = GOOD2.replace(",,,,", ",1,,,");
    let e = expect_err(&file(&[GOOD, &row]));
    assert!(matches!(e.kind, LogErrorKind::PartialGroup(_)));
    assert_eq!(e.column.as_deref(), Some("gnss_ve_mps"));
}

#[test]
fn incomplete_gnss_header() {
    let text = file(&[]).replace(",gnss_vd_mps", "");
    let e = expect_err(&text);
    assert!(matches!(e.kind, LogErrorKind::IncompleteGroup(_)));
}

#[test]
fn duplicate_column() {
    let text = file(&[]).replace("pitot_mps", "alt_m");
    let e = expect_err(&text);
    assert!(matches!(e.kind, LogErrorKind::DuplicateColumn));
}

#[test]
fn bad_metadata_value_and_line() {
    let text = file(&[GOOD]).replace("# vehicle = v1", "# mass_kg = heavy");
    let e = expect_err(&text);
    assert!(matches!(e.kind, LogErrorKind::BadMetadata(_)));
    assert_eq!(e.line, Some(2));
    let text = file(&[GOOD]).replace("# vehicle = v1", "# just a comment");
    assert!(matches!(
        expect_err(&text).kind,
        LogErrorKind::BadMetadata(_)
    ));
}

#[test]
fn no_header() {
    let e = expect_err(&format!("# format = {FORMAT_ID}\n"));
    assert!(matches!(e.kind, LogErrorKind::NoHeader));
}

#[test]
fn reader_stops_after_first_error() {
    let bad = GOOD2.replace("0.05", "x");
    let text = file(&[GOOD, &bad, GOOD2]);
    let r = FlightLogReader::new(text.as_bytes(), "m", ReaderOptions::default()).unwrap();
    let items: Vec<_> = r.collect();
    assert_eq!(items.len(), 2);
    assert!(items[0].is_ok() && items[1].is_err());
}

#[test]
fn unknown_columns_warned_once_and_keepable() {
    let text = file(&[GOOD, GOOD2])
        .replace("pitot_mps\n", "pitot_mps,ref_x,junk\n")
        .replace(",20\n", ",20,1.5,zz\n")
        .replace(",,,,\n", ",,,,,,\n");
    let r = FlightLogReader::new(text.as_bytes(), "m", ReaderOptions::default()).unwrap();
    assert_eq!(r.warnings().len(), 1);
    assert!(r.warnings()[0].contains("ref_x") && r.warnings()[0].contains("junk"));
    assert_eq!(r.collect::<Result<Vec<_>, _>>().unwrap().len(), 2);
    let opts = ReaderOptions {
        keep: vec!["ref_x".into()],
        ..Default::default()
    };
    let r = FlightLogReader::new(text.as_bytes(), "m", opts).unwrap();
    assert_eq!(r.extra_names(), ["ref_x".to_string()]);
    let rows = r.collect::<Result<Vec<_>, _>>().unwrap();
    assert_eq!(rows[0].extra, vec![Some(1.5)]);
    assert_eq!(rows[1].extra, vec![None]);
}

#[test]
fn metadata_known_and_unknown_keys() {
    let text = file(&[GOOD]).replace(
        "# vehicle = v1",
        "# vehicle = v1\n# mass_kg = 3.5\n# custom = hello = world",
    );
    let r = FlightLogReader::new(text.as_bytes(), "m", ReaderOptions::default()).unwrap();
    assert_eq!(r.metadata().mass_kg, Some(3.5));
    assert_eq!(r.metadata().vehicle.as_deref(), Some("v1"));
    assert_eq!(
        r.metadata().other,
        vec![("custom".to_string(), "hello = world".to_string())]
    );
    assert_eq!(r.metadata().other_value("custom"), Some("hello = world"));
    assert_eq!(r.metadata().other_value("mass_kg"), None);
    assert_eq!(r.metadata().other_value("absent"), None);
}

#[test]
fn write_read_round_trip_is_exact() {
    let meta = Metadata {
        vehicle: Some("sim-1".into()),
        aircraft: Some("x8".into()),
        mass_kg: Some(3.364),
        alpha_stall_rad: Some(0.2214),
        other: vec![("seed".into(), "7".into())],
        ..Default::default()
    };
    let mut rows = Vec::new();
    for i in 0..50 {
        let x = i as f64 * 0.1 + 1.0 / 3.0;
        rows.push(Row {
            t_s: i as f64 * 0.01,
            acc_body_mps2: [x, -x * 1e-7, -9.81 + x],
            gyro_body_radps: [1e-300, -0.0, x.sin()],
            euler_rad: [0.1, x.cos(), -3.0],
            alt_m: 150.0 + x,
            gnss_vel_ned_mps: (i % 5 == 0).then_some([x, 2.0 * x, -x]),
            pitot_mps: (i % 2 == 0).then_some(18.0 + x),
            throttle: Some(0.5),
            elevator_rad: Some(-0.01),
            aileron_rad: Some(0.0),
            rudder_rad: Some(0.0),
            truth: Truth {
                alpha_rad: Some(x / 7.0),
                wind_ned_mps: Some([1.0, -6.0, 0.1 * x]),
                vel_ned_mps: Some([x, x, x]),
                ..Default::default()
            },
            ..Default::default()
        });
    }
    let mut w = FlightLogWriter::new(Vec::new(), &meta, ColumnSet::all()).unwrap();
    for r in &rows {
        w.write_row(r).unwrap();
    }
    let bytes = w.finish().unwrap();
    let r = FlightLogReader::new(bytes.as_slice(), "rt", ReaderOptions::default()).unwrap();
    assert_eq!(r.metadata(), &meta);
    assert!(r.warnings().is_empty());
    let back: Vec<Row> = r.collect::<Result<_, _>>().unwrap();
    assert_eq!(back, rows);
}

#[test]
fn the_pitot_state_is_read_and_a_code_that_is_no_state_is_named() {
    let text = |cell: &str| {
        format!("# format = {FORMAT_ID}\n{HEADER},true_pitot_state\n{GOOD},0\n{GOOD2},{cell}\n")
    };
    let rows = read_all(&text("4")).unwrap();
    assert_eq!(rows[0].truth.pitot_state, Some(0));
    assert_eq!(rows[1].truth.pitot_state, Some(4));
    assert_eq!(read_all(&text("")).unwrap()[1].truth.pitot_state, None);
    for bad in ["6", "2.5", "-1", "NaN", "inf"] {
        let e = expect_err(&text(bad));
        assert!(
            matches!(e.kind, LogErrorKind::BadPitotState(_)),
            "{bad}: {e}"
        );
        assert_eq!(e.column.as_deref(), Some("true_pitot_state"));
    }
}
