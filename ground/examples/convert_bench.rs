//! Conversion speed of a long PX4 ULog: a synthetic 20-minute log in PX4's own topic layouts
//! (sensor_combined and vehicle_attitude at 200 Hz, airspeed 50 Hz, vehicle_air_data 20 Hz,
//! vehicle_gps_position 5 Hz), converted to CSV v1 by `ground convert`'s code.
//!
//! `cargo run --release -p ground --example convert_bench -- [--minutes 20] [--runs 3]`
//! prints one JSON line per run: log size, rows, seconds.

use std::io::Write;

const FORMATS: [&str; 5] = [
    "sensor_combined:uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;\
     int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;\
     uint32_t accelerometer_integral_dt;uint8_t accelerometer_clipping;uint8_t[3] _padding0;",
    "vehicle_attitude:uint64_t timestamp;float[4] q;float[4] delta_q_reset;\
     uint8_t quat_reset_counter;uint8_t[7] _padding0;",
    "airspeed:uint64_t timestamp;float indicated_airspeed_m_s;float true_airspeed_m_s;\
     float air_temperature_celsius;float confidence;",
    "vehicle_air_data:uint64_t timestamp;uint64_t timestamp_sample;uint32_t baro_device_id;\
     float baro_alt_meter;float baro_temp_celcius;float baro_pressure_pa;float rho;",
    "vehicle_gps_position:uint64_t timestamp;float vel_n_m_s;float vel_e_m_s;float vel_d_m_s;\
     uint8_t fix_type;bool vel_ned_valid;uint8_t[2] _padding0;",
];

fn msg(out: &mut Vec<u8>, typ: u8, payload: &[u8]) {
    out.extend((payload.len() as u16).to_le_bytes());
    out.push(typ);
    out.extend(payload);
}

fn data(out: &mut Vec<u8>, id: u16, t_us: u64, fields: &[u8]) {
    let mut p = id.to_le_bytes().to_vec();
    p.extend(t_us.to_le_bytes());
    p.extend(fields);
    msg(out, b'D', &p);
}

fn floats(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A ULog of `minutes` of flight.
fn synthetic_ulog(minutes: f64) -> Vec<u8> {
    let mut out = airdata::aplog::ulog::MAGIC.to_vec();
    out.push(1);
    out.extend(0u64.to_le_bytes());
    for f in FORMATS {
        msg(&mut out, b'F', f.as_bytes());
    }
    for (id, name) in [
        "sensor_combined",
        "vehicle_attitude",
        "airspeed",
        "vehicle_air_data",
        "vehicle_gps_position",
    ]
    .iter()
    .enumerate()
    {
        let mut p = vec![0u8];
        p.extend((id as u16).to_le_bytes());
        p.extend(name.as_bytes());
        msg(&mut out, b'A', &p);
    }
    let n = (minutes * 60.0 * 200.0) as u64;
    for k in 0..n {
        let t_us = 1_000_000 + k * 5_000;
        let s = (k as f32 * 0.01).sin();
        let mut imu = floats(&[0.01 * s, 0.02, -0.01]);
        imu.extend(5000u32.to_le_bytes());
        imu.extend(0i32.to_le_bytes());
        imu.extend(floats(&[0.3, 0.1 * s, -9.7]));
        imu.extend(5000u32.to_le_bytes());
        imu.extend([0u8; 4]);
        data(&mut out, 0, t_us, &imu);
        let (h, c) = (0.1 * s).sin_cos();
        let mut att = floats(&[c, 0.0, 0.0, h, 1.0, 0.0, 0.0, 0.0]);
        att.extend([0u8; 8]);
        data(&mut out, 1, t_us, &att);
        if k % 4 == 0 {
            data(&mut out, 2, t_us, &floats(&[17.5, 18.0 + s, 15.0, 1.0]));
        }
        if k % 10 == 0 {
            let mut air = t_us.to_le_bytes().to_vec();
            air.extend(1u32.to_le_bytes());
            air.extend(floats(&[100.0 + s, 30.0, 95_000.0, 1.14]));
            data(&mut out, 3, t_us, &air);
        }
        if k % 40 == 0 {
            let mut gps = floats(&[12.0, 13.0 * s, 0.2]);
            gps.extend([3u8, 1, 0, 0]);
            data(&mut out, 4, t_us, &gps);
        }
    }
    out
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let value = |name: &str, default: f64| -> f64 {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let (minutes, runs) = (value("--minutes", 20.0), value("--runs", 3.0) as usize);
    let dir = tempfile::tempdir()?;
    let log = dir.path().join("long.ulg");
    let bytes = synthetic_ulog(minutes);
    std::fs::File::create(&log)?.write_all(&bytes)?;
    for _ in 0..runs {
        let start = std::time::Instant::now();
        let c = ground::convert::convert(&log, &dir.path().join("long.csv"), None)?;
        let seconds = start.elapsed().as_secs_f64();
        println!(
            "{}",
            serde_json::json!({
                "minutes": minutes, "log_mb": bytes.len() as f64 / 1e6, "rows": c.rows,
                "seconds": seconds, "warnings": c.warnings,
            })
        );
    }
    Ok(())
}
