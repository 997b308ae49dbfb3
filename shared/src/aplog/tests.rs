//! Unit tests of the decoders on logs built here byte by byte (the real logs and the
//! reference decoders are compared in `tests/tests/autopilot_logs.rs`).

use super::rows::euler_from_quaternion;
use super::*;

/// A ULog file: header, then messages (type, payload).
fn ulog(messages: &[(u8, Vec<u8>)]) -> Vec<u8> {
    let mut b = ulog::MAGIC.to_vec();
    b.push(1);
    b.extend(0u64.to_le_bytes());
    for (t, p) in messages {
        b.extend((p.len() as u16).to_le_bytes());
        b.push(*t);
        b.extend(p);
    }
    b
}

fn add(multi: u8, id: u16, name: &str) -> (u8, Vec<u8>) {
    let mut p = vec![multi];
    p.extend(id.to_le_bytes());
    p.extend(name.as_bytes());
    (b'A', p)
}

fn data(id: u16, t_us: u64, rest: &[u8]) -> (u8, Vec<u8>) {
    let mut p = id.to_le_bytes().to_vec();
    p.extend(t_us.to_le_bytes());
    p.extend(rest);
    (b'D', p)
}

fn fmt(text: &str) -> (u8, Vec<u8>) {
    (b'F', text.as_bytes().to_vec())
}

#[test]
fn ulog_nested_arrays_and_multi_ids_decode() {
    let mut v = Vec::new();
    for x in [1.5f32, -2.0, 3.25] {
        v.extend(x.to_le_bytes());
    }
    v.extend(7i16.to_le_bytes());
    v.extend([0u8; 2]);
    let file = ulog(&[
        fmt("inner:float[3] v;int16_t k;uint8_t[2] _padding0;"),
        fmt("outer:uint64_t timestamp;inner a;"),
        add(0, 1, "outer"),
        add(1, 2, "outer"),
        data(1, 10, &v),
        data(2, 20, &v[..14]), // trailing padding left out, as PX4's logger does
        data(1, 30, &v[..10]), // too short: counted
        (b'O', 50u16.to_le_bytes().to_vec()),
        (b'Z', vec![1, 2, 3]), // unknown type: skipped
    ]);
    let want = Want::default().add("outer", &["a.v[1]", "a.k", "nope"]);
    let d = ulog::decode(&file, &want).unwrap();
    let s0 = d.get("outer", 0).unwrap();
    assert_eq!(s0.t_us, vec![10]);
    assert_eq!(s0.fields, vec!["a.v[1]", "a.k"]);
    assert_eq!(s0.field("a.v[1]"), Some(&[-2.0][..]));
    assert_eq!(s0.field("a.k"), Some(&[7.0][..]));
    assert_eq!(d.get("outer", 1).unwrap().t_us, vec![20]);
    let w = d.warnings.join("\n");
    assert!(w.contains("1 data messages not the size"), "{w}");
    assert!(w.contains("1 dropouts") && w.contains("50 ms"), "{w}");
    assert!(w.contains("1 messages of unknown type"), "{w}");
}

#[test]
fn ulog_hostile_formats_are_errors_not_panics() {
    // a format that contains itself
    let f = ulog(&[fmt("a:uint64_t timestamp;a x;"), add(0, 1, "a")]);
    let e = ulog::decode(&f, &Want::default().add("a", &[])).unwrap_err();
    assert!(e.to_string().contains("nests deeper"), "{e}");
    // an array larger than a message
    let f = ulog(&[fmt("b:uint64_t timestamp;double[10000] x;"), add(0, 1, "b")]);
    let e = ulog::decode(&f, &Want::default().add("b", &[])).unwrap_err();
    assert!(e.to_string().contains("too large"), "{e}");
    // a partial last message and short messages of every kind
    let mut f = ulog(&[
        (b'A', vec![]),
        (b'I', vec![200]),
        (b'P', vec![]),
        (b'D', vec![1]),
    ]);
    f.extend([10, 0, b'D', 1]);
    let d = ulog::decode(&f, &Want::default()).unwrap();
    let w = d.warnings.join("\n");
    assert!(w.contains("bytes of a partial message"), "{w}");
    assert!(w.contains("malformed subscription"), "{w}");
    // not a ULog at all
    assert!(ulog::decode(b"ULog", &Want::default()).is_err());
}

/// A DataFlash message: header, type, payload.
fn df(t: u8, p: &[u8]) -> Vec<u8> {
    let mut b = vec![0xa3, 0x95, t];
    b.extend(p);
    b
}

fn df_fmt(t: u8, len: u8, name: &str, format: &str, cols: &str) -> Vec<u8> {
    let mut p = vec![t, len];
    let pad = |s: &str, n: usize| {
        let mut v = s.as_bytes().to_vec();
        v.resize(n, 0);
        v
    };
    p.extend(pad(name, 4));
    p.extend(pad(format, 16));
    p.extend(pad(cols, 64));
    df(0x80, &p)
}

#[test]
fn dataflash_scaled_fields_resync_and_truncation() {
    let mut f = df_fmt(0x80, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns");
    f.extend(df_fmt(
        10,
        3 + 8 + 2 + 4 + 1,
        "ATT",
        "QcLB",
        "TimeUS,Roll,Lat,I",
    ));
    f.extend(df_fmt(11, 2, "BAD", "Q", "TimeUS"));
    let att = |t: u64, roll_cd: i16, inst: u8| {
        let mut p = t.to_le_bytes().to_vec();
        p.extend(roll_cd.to_le_bytes());
        p.extend(123_456_789i32.to_le_bytes());
        p.push(inst);
        df(10, &p)
    };
    f.extend(att(1000, -1234, 0));
    f.extend([1, 2, 3]); // junk between messages
    f.extend(att(2000, 4500, 1));
    f.extend(df(99, &[0; 4])); // a type no FMT defined
    let last = att(3000, 1, 0);
    f.extend(&last[..last.len() - 2]);
    let d = dataflash::decode(&f, &Want::default().add("ATT", &["Roll", "Lat"])).unwrap();
    let s = d.get("ATT", 0).unwrap();
    assert_eq!(s.t_us, vec![1000]);
    assert!((s.field("Roll").unwrap()[0] + 12.34).abs() < 1e-12);
    assert!((s.field("Lat").unwrap()[0] - 12.345_678_9).abs() < 1e-9);
    assert_eq!(d.get("ATT", 1).unwrap().field("Roll"), Some(&[45.0][..]));
    let w = d.warnings.join("\n");
    assert!(w.contains("3 bytes between messages"), "{w}");
    assert!(w.contains("1 malformed FMT"), "{w}");
    assert!(w.contains("no FMT defined"), "{w}");
    assert!(w.contains("partial last message"), "{w}");
}

#[test]
fn formats_are_told_apart_by_content() {
    assert_eq!(detect(&ulog(&[])), Format::ULog);
    assert_eq!(
        detect(&df_fmt(0x80, 89, "FMT", "BBnNZ", "a")),
        Format::DataFlash
    );
    assert_eq!(detect(b"# format = airdata-flightlog-csv/1\n"), Format::Csv);
    assert_eq!(detect(b""), Format::Csv);
}

#[test]
fn euler_from_quaternion_matches_the_rotation_matrix() {
    // a second implementation: the quaternion's rotation matrix against r_ned_from_body
    for (r, p, y) in [(0.3, -0.2, 2.5), (-1.2, 0.7, -3.0), (0.0, 1.4, 0.1)] {
        let m = crate::frames::r_ned_from_body(r, p, y);
        let w = (1.0 + m[(0, 0)] + m[(1, 1)] + m[(2, 2)]).sqrt() / 2.0;
        let q = [
            w,
            (m[(2, 1)] - m[(1, 2)]) / (4.0 * w),
            (m[(0, 2)] - m[(2, 0)]) / (4.0 * w),
            (m[(1, 0)] - m[(0, 1)]) / (4.0 * w),
        ];
        let e = euler_from_quaternion(q);
        for (a, b) in e.iter().zip([r, p, y]) {
            assert!((a - b).abs() < 1e-9, "{e:?} against {r} {p} {y}");
        }
    }
}

#[test]
fn rows_hold_attitude_and_put_sparse_samples_once() {
    let b = RowBuilder {
        imu: (0..10)
            .map(|i| (1000 + i * 10_000, [0.0, 0.0, -9.8, 0.0, 0.0, 0.0]))
            .collect(),
        attitude: vec![(5_000, [0.1, 0.2, 0.3]), (45_000, [0.4, 0.5, 0.6])],
        alt_m: vec![(0, [10.0])],
        gnss_vel_ned_mps: vec![(30_000, [1.0, 2.0, 3.0]), (30_500, [4.0, 5.0, 6.0])],
        ..RowBuilder::default()
    };
    let m = b.build(MapOptions::default()).unwrap();
    // the first IMU sample (1000 us) is before the first attitude
    assert_eq!(m.rows.len(), 9);
    assert_eq!(m.t0_us, 11_000);
    assert_eq!(m.rows[0].t_s, 0.0);
    assert_eq!(m.rows[3].euler_rad, [0.1, 0.2, 0.3]);
    assert_eq!(m.rows[4].euler_rad, [0.4, 0.5, 0.6]);
    let gnss: Vec<_> = m.rows.iter().filter_map(|r| r.gnss_vel_ned_mps).collect();
    assert_eq!(gnss, vec![[4.0, 5.0, 6.0]]);
    let w = m.warnings.join("\n");
    assert!(w.contains("1 IMU samples before the first attitude"), "{w}");
    assert!(w.contains("1 GNSS or airspeed samples replaced"), "{w}");
}

#[test]
fn ulog_formats_that_would_expand_without_end_are_refused_quickly() {
    let start = std::time::Instant::now();
    // empty formats nested in arrays: no size, refused (they would cost 50^6 expansions)
    let mut msgs = vec![fmt("l6:")];
    for d in (0..6).rev() {
        let fields: String = (0..50).map(|i| format!("l{}[1000] f{i};", d + 1)).collect();
        msgs.push(fmt(&format!("l{d}:{fields}")));
    }
    msgs.push(fmt("top:uint64_t timestamp;l0 a;"));
    msgs.push(add(0, 1, "top"));
    let e = ulog::decode(&ulog(&msgs), &Want::default().add("top", &[])).unwrap_err();
    assert!(e.to_string().contains("has no size"), "{e}");
    // a wide format subscribed 2000 times: flattened once, each subscription keeps only
    // its timestamp and wanted fields
    let wide: String = (0..4000).map(|i| format!("float v{i};")).collect();
    let mut msgs = vec![fmt(&format!("w:uint64_t timestamp;{wide}"))];
    msgs.extend((0..2000).map(|id| add((id % 200) as u8, id, "w")));
    let d = ulog::decode(&ulog(&msgs), &Want::default().add("w", &["v7"])).unwrap();
    assert_eq!(d.get("w", 3).unwrap().fields, vec!["v7"]);
    assert!(
        start.elapsed() < std::time::Duration::from_secs(2),
        "{:?}",
        start.elapsed()
    );
}

#[test]
fn demands_become_surfaces_with_beard_and_mclains_signs_only_with_throws() {
    let b = RowBuilder {
        imu: (0..4).map(|i| (i * 10_000, [0.0; 6])).collect(),
        attitude: vec![(0, [0.0; 3])],
        alt_m: vec![(0, [0.0])],
        // right roll, nose up, nose right, each half
        demands: vec![(5_000, [0.5, 0.5, 0.5])],
        throttle: vec![(5_000, [0.7])],
        ..RowBuilder::default()
    };
    let throws: SurfaceThrows = "20,25,30".parse().unwrap();
    let m = b.clone().build(MapOptions {
        surface_throws: Some(throws),
        ..Default::default()
    });
    let m = m.unwrap();
    // held from the first row at or after the demand
    assert_eq!(m.rows[0].aileron_rad, None);
    let r = &m.rows[1];
    assert!((r.aileron_rad.unwrap() - 10f64.to_radians()).abs() < 1e-12);
    // nose up is a negative (trailing edge up) elevator; nose right a negative rudder
    assert!((r.elevator_rad.unwrap() + 12.5f64.to_radians()).abs() < 1e-12);
    assert!((r.rudder_rad.unwrap() + 15f64.to_radians()).abs() < 1e-12);
    assert_eq!(r.throttle, Some(0.7));
    assert!(m.columns.contains(&"elevator_rad") && m.columns.contains(&"throttle"));
    // without throws: the throttle, no surfaces, and the reason
    let m = b.build(MapOptions::default()).unwrap();
    assert_eq!(
        (m.rows[1].elevator_rad, m.rows[1].throttle),
        (None, Some(0.7))
    );
    assert!(!m.columns.contains(&"elevator_rad"));
    assert!(
        m.warnings.iter().any(|w| w.contains("no surface throws")),
        "{:?}",
        m.warnings
    );
    for bad in [
        "20,25",
        "0,25,25",
        "20,25,-1",
        "20,25,91",
        "a,b,c",
        "20,25,NaN",
    ] {
        assert!(bad.parse::<SurfaceThrows>().is_err(), "{bad}");
    }
}

#[test]
fn servo_outputs_invert_ardupilots_pulse_mapping() {
    use std::collections::BTreeMap;
    let mut params = BTreeMap::new();
    // aileron reversed with an off-centre trim, elevator, throttle reversed, no rudder
    for (n, f, min, max, trim, rev) in [
        (1, 4.0, 1000.0, 2000.0, 1557.0, 1.0),
        (2, 19.0, 1100.0, 1900.0, 1500.0, 0.0),
        (3, 70.0, 1100.0, 1900.0, 1100.0, 1.0),
    ] {
        for (k, v) in [
            ("FUNCTION", f),
            ("MIN", min),
            ("MAX", max),
            ("TRIM", trim),
            ("REVERSED", rev),
        ] {
            params.insert(format!("SERVO{n}_{k}"), v);
        }
    }
    let rcou = Series {
        t_us: vec![1, 2],
        fields: vec!["C1".into(), "C2".into(), "C3".into()],
        // pwm_from_angle of 0.5 reversed: trim - 0.5 (trim - min); of -0.25: trim - 0.25 x 400
        values: vec![
            vec![1557.0 - 278.5, 1557.0],
            vec![1400.0, 1900.0],
            vec![1900.0, 1300.0],
        ],
    };
    let (d, t) = servo_demands(&params, &rcou).unwrap();
    assert!((d[0].1[0] - 0.5).abs() < 1e-12 && (d[0].1[1] + 0.25).abs() < 1e-12);
    assert_eq!((d[0].1[2], d[1].1[0], d[1].1[1]), (0.0, 0.0, 1.0));
    assert!((t[0].1[0] - 0.0).abs() < 1e-12 && (t[1].1[0] - 0.75).abs() < 1e-12);
    // a pulse width of 0 (an output not driven) or far out of range is no demand
    let mut bad = rcou.clone();
    bad.values[0][0] = 0.0;
    bad.values[1][1] = 2500.0;
    let (d, _) = servo_demands(&params, &bad).unwrap();
    assert!(d[0].1[0].is_nan() && d[1].1[1].is_nan());
    // an elevon is not unmixed: said
    params.insert("SERVO2_FUNCTION".into(), 77.0);
    let e = servo_demands(&params, &rcou).unwrap_err();
    assert!(e.contains("elevon"), "{e}");
    params.insert("SERVO2_FUNCTION".into(), 0.0);
    assert!(servo_demands(&params, &rcou)
        .unwrap_err()
        .contains("no elevator servo"));
}

/// A DataFlash log of IMU, ATT and BARO messages whose FMTU gives the IMU's units `imu`.
fn dataflash_with_units(imu: &str) -> Vec<u8> {
    let mut f = df_fmt(0x80, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns");
    f.extend(df_fmt(
        20,
        3 + 8 + 24,
        "IMU",
        "Qffffff",
        "TimeUS,AccX,AccY,AccZ,GyrX,GyrY,GyrZ",
    ));
    f.extend(df_fmt(
        21,
        3 + 8 + 12,
        "ATT",
        "Qfff",
        "TimeUS,Roll,Pitch,Yaw",
    ));
    f.extend(df_fmt(22, 3 + 8 + 8, "BARO", "Qff", "TimeUS,Alt,Press"));
    f.extend(df_fmt(
        23,
        3 + 8 + 1 + 32,
        "FMTU",
        "QBNN",
        "TimeUS,FmtType,UnitIds,MultIds",
    ));
    let fmtu = |ty: u8, units: &str| {
        let mut p = 0u64.to_le_bytes().to_vec();
        p.push(ty);
        for s in [units, ""] {
            let mut v = s.as_bytes().to_vec();
            v.resize(16, 0);
            p.extend(v);
        }
        df(23, &p)
    };
    f.extend(fmtu(20, imu));
    f.extend(fmtu(21, "sddh"));
    f.extend(fmtu(22, "smP"));
    let floats = |t: u64, v: &[f32]| {
        let mut p = t.to_le_bytes().to_vec();
        v.iter().for_each(|x| p.extend(x.to_le_bytes()));
        p
    };
    f.extend(df(21, &floats(1000, &[1.0, 2.0, 3.0])));
    f.extend(df(22, &floats(1000, &[10.0, 95_000.0])));
    for t in [2000, 3000] {
        f.extend(df(20, &floats(t, &[0.0, 0.0, -9.8, 0.1, 0.0, 0.0])));
    }
    f
}

#[test]
fn dataflash_units_are_checked_against_the_mapping() {
    let good = dataflash_with_units("soooEEE");
    let d = dataflash::decode(&good, &Want::default()).unwrap();
    assert_eq!(d.units["IMU"]["GyrZ"], 'E');
    assert_eq!(d.units["ATT"]["Yaw"], 'h');
    let m = ardupilot::read(&good, "units", MapOptions::default()).unwrap();
    assert_eq!(m.rows.len(), 2);
    assert!((m.rows[0].euler_rad[0] - 1f64.to_radians()).abs() < 1e-12);
    // gyros declared in degrees per second: refused, not guessed
    let bad = dataflash_with_units("soookkk");
    let e = ardupilot::read(&bad, "units", MapOptions::default()).unwrap_err();
    assert!(e.to_string().contains("IMU.GyrX is in unit 'k'"), "{e}");
}
