//! ArduPilot DataFlash (binary `.bin`) decoder.
//!
//! Messages of `A3 95 type payload`; FMT messages (type 128) give each type its name, its
//! length (header included), its format characters and its column names. The format
//! characters are those of ArduPilot's `LogStructure.h` (as pymavlink reads them): integers
//! `b B h H i I q Q M`, floats `f d g`, scaled `c C` (int16/uint16 / 100), `e E`
//! (int32/uint32 / 100), `L` (int32 / 1e7, latitude/longitude in degrees), strings `n N Z`
//! and `a` (`int16[32]`). Scaled values are divided, as pymavlink does: `x / 100` is the nearest
//! double to the decimal, `x * 0.01` is not always. Times are the `TimeUS` column (or `TimeMS`), microseconds; the
//! instance of a message is its `I` column (or `C`, the EKF core), else 0.
//!
//! `FMTU` messages (newer logs) give each field's unit: kept in [`Decoded::units`] so that
//! the mapping can check them.
//!
//! Hostile input: bytes that are not a message header are skipped up to the next header and
//! counted; an FMT whose length does not match its format makes its messages skipped (by
//! their length) and counted; a partial last message is counted.

use super::{AplogError, Decoded, Series, Skipped, Want};
use std::collections::BTreeMap;

const FORMAT: &str = "ArduPilot DataFlash";
const HEAD: [u8; 2] = [0xa3, 0x95];
const FMT_TYPE: u8 = 0x80;
const FMT_LEN: usize = 89;

/// Does the file start like a DataFlash log (a header and an FMT message)?
pub fn is_dataflash(head: &[u8]) -> bool {
    head.len() >= 3 && head[..2] == HEAD && head[2] == FMT_TYPE
}

/// Size of a format character's field, bytes.
fn char_size(c: u8) -> Option<usize> {
    Some(match c {
        b'b' | b'B' | b'M' => 1,
        b'h' | b'H' | b'c' | b'C' | b'g' => 2,
        b'i' | b'I' | b'f' | b'e' | b'E' | b'L' | b'n' => 4,
        b'd' | b'q' | b'Q' => 8,
        b'N' => 16,
        b'Z' | b'a' => 64,
        _ => return None,
    })
}

/// The numeric value of a field (None for strings and arrays).
fn char_value(c: u8, b: &[u8]) -> Option<f64> {
    fn arr<const N: usize>(b: &[u8]) -> Option<[u8; N]> {
        b.get(..N)?.try_into().ok()
    }
    Some(match c {
        b'b' => f64::from(i8::from_le_bytes(arr(b)?)),
        b'B' | b'M' => f64::from(*b.first()?),
        b'h' => f64::from(i16::from_le_bytes(arr(b)?)),
        b'H' => f64::from(u16::from_le_bytes(arr(b)?)),
        b'c' => f64::from(i16::from_le_bytes(arr(b)?)) / 100.0,
        b'C' => f64::from(u16::from_le_bytes(arr(b)?)) / 100.0,
        b'g' => half(u16::from_le_bytes(arr(b)?)),
        b'i' => f64::from(i32::from_le_bytes(arr(b)?)),
        b'I' => f64::from(u32::from_le_bytes(arr(b)?)),
        b'f' => f64::from(f32::from_le_bytes(arr(b)?)),
        b'e' => f64::from(i32::from_le_bytes(arr(b)?)) / 100.0,
        b'E' => f64::from(u32::from_le_bytes(arr(b)?)) / 100.0,
        b'L' => f64::from(i32::from_le_bytes(arr(b)?)) / 1e7,
        b'd' => f64::from_le_bytes(arr(b)?),
        b'q' => i64::from_le_bytes(arr(b)?) as f64,
        b'Q' => u64::from_le_bytes(arr(b)?) as f64,
        _ => return None,
    })
}

/// IEEE 754 half precision to f64.
fn half(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = i32::from((h >> 10) & 0x1f);
    let frac = f64::from(h & 0x3ff);
    sign * match exp {
        0 => frac * 2f64.powi(-24),
        31 if frac == 0.0 => f64::INFINITY,
        31 => f64::NAN,
        _ => (1.0 + frac / 1024.0) * 2f64.powi(exp - 15),
    }
}

fn text(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).trim().to_string()
}

/// One message type from its FMT.
#[derive(Debug, Clone)]
struct Type {
    name: String,
    /// Length with the 3 header bytes.
    len: usize,
    /// (format char, offset in the payload, column name); empty when the FMT's length does
    /// not match its format (the messages are then skipped by their length).
    cols: Vec<(u8, usize, String)>,
}

impl Type {
    fn from_fmt(p: &[u8]) -> Option<(u8, Self)> {
        let (&ty, &len) = (p.first()?, p.get(1)?);
        let name = text(p.get(2..6)?);
        let format = p.get(6..22)?;
        let format = &format[..format.iter().position(|&c| c == 0).unwrap_or(16)];
        let columns = text(p.get(22..86)?);
        let names: Vec<&str> = columns.split(',').collect();
        let len = usize::from(len);
        let mut cols = Vec::new();
        let mut off = 0;
        for (i, &c) in format.iter().enumerate() {
            let size = char_size(c)?;
            cols.push((c, off, names.get(i).unwrap_or(&"").to_string()));
            off += size;
        }
        if off + 3 != len || names.len() != format.len() {
            cols.clear();
        }
        (len >= 3).then_some((ty, Type { name, len, cols }))
    }

    fn value(&self, p: &[u8], col: &str) -> Option<f64> {
        let (c, off, _) = self.cols.iter().find(|(_, _, n)| n == col)?;
        char_value(*c, p.get(*off..)?)
    }

    fn string(&self, p: &[u8], col: &str) -> Option<String> {
        let (c, off, _) = self.cols.iter().find(|(_, _, n)| n == col)?;
        let n = char_size(*c)?;
        matches!(c, b'n' | b'N' | b'Z').then(|| text(p.get(*off..off + n).unwrap_or_default()))
    }
}

/// Decodes a DataFlash log held in memory; only the messages and fields of `want` are kept.
pub fn decode(bytes: &[u8], want: &Want) -> Result<Decoded, AplogError> {
    if !is_dataflash(bytes) {
        return Err(AplogError::Decode {
            format: FORMAT,
            offset: 0,
            what: "not a DataFlash log (no message header with a FMT message at the start)".into(),
        });
    }
    let mut types: BTreeMap<u8, Type> = BTreeMap::new();
    let fmt_cols = [
        (b'B', "Type"),
        (b'B', "Length"),
        (b'n', "Name"),
        (b'N', "Format"),
    ];
    let mut off = 0;
    let mut cols: Vec<(u8, usize, String)> = Vec::new();
    for (c, n) in fmt_cols.iter().chain([(b'Z', "Columns")].iter()) {
        cols.push((*c, off, n.to_string()));
        off += char_size(*c).unwrap_or(0);
    }
    types.insert(
        FMT_TYPE,
        Type {
            name: "FMT".into(),
            len: FMT_LEN,
            cols,
        },
    );
    let mut out = Decoded::default();
    let mut skipped = Skipped::default();
    let mut dropped_keys = 0;
    let mut fmtu: BTreeMap<u8, String> = BTreeMap::new();
    let mut pos = 0;
    while pos + 3 <= bytes.len() {
        if bytes[pos..pos + 2] != HEAD {
            let next = find_head(bytes, pos + 1);
            skipped.add(
                "bytes between messages skipped (not a message header)",
                (next - pos) as u64,
            );
            pos = next;
            continue;
        }
        let Some(t) = types.get(&bytes[pos + 2]) else {
            skipped.add(
                "messages of a type no FMT defined (skipped to the next header)",
                1,
            );
            pos = find_head(bytes, pos + 1);
            continue;
        };
        let end = pos + t.len;
        let Some(p) = bytes.get(pos + 3..end) else {
            skipped.add(
                "bytes of a partial last message not read",
                (bytes.len() - pos) as u64,
            );
            break;
        };
        if t.cols.is_empty() {
            skipped.add("messages whose FMT length does not match its format", 1);
        } else if bytes[pos + 2] == FMT_TYPE {
            // (the FMT of FMT itself is the built-in one)
            match Type::from_fmt(p) {
                Some((ty, t)) if ty != FMT_TYPE => {
                    types.insert(ty, t);
                }
                Some(_) => {}
                None => skipped.add("malformed FMT messages", 1),
            }
        } else {
            let t = t.clone();
            if t.name == "FMTU" && fmtu.len() < 256 {
                if let (Some(ty), Some(u)) = (t.value(p, "FmtType"), t.string(p, "UnitIds")) {
                    fmtu.insert(ty.clamp(0.0, 255.0) as u8, u);
                }
            }
            if let Err(what) = take(&t, p, want, &mut out, &mut dropped_keys) {
                skipped.add(what, 1);
            }
        }
        pos = end;
    }
    skipped.add("info or parameter entries beyond the limit", dropped_keys);
    out.units = units(&types, &fmtu);
    out.warnings = skipped.into_warnings(FORMAT);
    Ok(out)
}

/// The units of each message's fields: its FMTU's unit characters, column by column.
fn units(
    types: &BTreeMap<u8, Type>,
    fmtu: &BTreeMap<u8, String>,
) -> BTreeMap<String, BTreeMap<String, char>> {
    fmtu.iter()
        .filter_map(|(ty, ids)| {
            let t = types.get(ty)?;
            let cols = t.cols.iter().zip(ids.chars());
            Some((
                t.name.clone(),
                cols.map(|((_, _, n), u)| (n.clone(), u)).collect(),
            ))
        })
        .collect()
}

fn find_head(bytes: &[u8], from: usize) -> usize {
    bytes
        .get(from..)
        .and_then(|b| b.windows(2).position(|w| w == HEAD))
        .map_or(bytes.len(), |i| from + i)
}

/// Keeps one message's wanted values (and parameters and texts); the error says why a
/// wanted message was not kept.
fn take(
    t: &Type,
    p: &[u8],
    want: &Want,
    out: &mut Decoded,
    dropped: &mut u64,
) -> Result<(), &'static str> {
    match t.name.as_str() {
        "PARM" => {
            if let (Some(n), Some(v)) = (t.string(p, "Name"), t.value(p, "Value")) {
                out.put_param(n, v, dropped);
            }
        }
        "MSG" => {
            if let Some(m) = t.string(p, "Message") {
                let k = format!("msg[{}]", out.info.len());
                out.put_info(k, m, dropped);
            }
        }
        _ => {}
    }
    let Some(fields) = want.fields(&t.name) else {
        return Ok(());
    };
    let time = t
        .value(p, "TimeUS")
        .or_else(|| t.value(p, "TimeMS").map(|ms| ms * 1000.0))
        .ok_or("wanted messages without a time column")?;
    let instance = t.value(p, "I").or_else(|| t.value(p, "C")).unwrap_or(0.0);
    let instance = instance.clamp(0.0, 255.0) as u8;
    let s: &mut Series = out.series.entry((t.name.clone(), instance)).or_default();
    if s.fields.is_empty() && s.t_us.is_empty() {
        s.fields = fields
            .iter()
            .filter(|f| t.cols.iter().any(|(_, _, n)| n == *f))
            .cloned()
            .collect();
        s.values = vec![Vec::new(); s.fields.len()];
    }
    let values: Vec<f64> = s
        .fields
        .iter()
        .map(|f| t.value(p, f))
        .collect::<Option<_>>()
        .ok_or("messages lacking a field an earlier FMT of their name had")?;
    if s.t_us.len() >= super::MAX_SAMPLES {
        return Err("messages of a name beyond the most read (MAX_SAMPLES) not read");
    }
    s.t_us.push(time.max(0.0) as u64);
    for (c, v) in s.values.iter_mut().zip(values) {
        c.push(v);
    }
    Ok(())
}
