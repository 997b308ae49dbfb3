//! PX4 ULog decoder (file format versions 0 and 1, as documented at
//! docs.px4.io "ULog File Format").
//!
//! A 16-byte header (magic, version, start time), then messages of `u16 size, u8 type,
//! payload`. Formats (`F`) describe topics as fields of primitive types, arrays and nested
//! formats; subscriptions (`A`) bind a message id and multi id to a format; data (`D`) carry
//! a subscription's samples, whose first field is the `timestamp` in microseconds. Info
//! (`I`, `M`), parameters (`P`, `Q`), log text (`L`, `C`), sync (`S`) and dropouts (`O`)
//! are read or counted; unknown message types are skipped, as the format asks. Appended
//! data (the flag-bits message's offsets) is read from its offsets.
//!
//! Hostile input: every length is checked against the message it is in; a format can nest
//! at most [`MAX_DEPTH`] deep and be no larger than a message can carry; data that does not
//! fit its format is counted, not guessed at.

use super::{AplogError, Decoded, Skipped, Want};
use std::collections::BTreeMap;
use std::rc::Rc;

/// The first seven bytes of every ULog file.
pub const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];

/// Deepest nesting of formats followed.
pub const MAX_DEPTH: usize = 8;

const FORMAT: &str = "PX4 ULog";
const HEADER_LEN: usize = 16;
/// A message's payload is at most this long (its size is a u16).
const MAX_PAYLOAD: usize = u16::MAX as usize;

/// Does the file start like a ULog?
pub fn is_ulog(head: &[u8]) -> bool {
    head.starts_with(&MAGIC)
}

/// Primitive field types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Prim {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
    Bool,
    Char,
}

impl Prim {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "int8_t" => Prim::I8,
            "uint8_t" => Prim::U8,
            "int16_t" => Prim::I16,
            "uint16_t" => Prim::U16,
            "int32_t" => Prim::I32,
            "uint32_t" => Prim::U32,
            "int64_t" => Prim::I64,
            "uint64_t" => Prim::U64,
            "float" => Prim::F32,
            "double" => Prim::F64,
            "bool" => Prim::Bool,
            "char" => Prim::Char,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Prim::I8 | Prim::U8 | Prim::Bool | Prim::Char => 1,
            Prim::I16 | Prim::U16 => 2,
            Prim::I32 | Prim::U32 | Prim::F32 => 4,
            Prim::I64 | Prim::U64 | Prim::F64 => 8,
        }
    }

    /// The value at the start of `b` (which holds at least `size()` bytes), as f64.
    fn read(self, b: &[u8]) -> Option<f64> {
        fn arr<const N: usize>(b: &[u8]) -> Option<[u8; N]> {
            b.get(..N)?.try_into().ok()
        }
        Some(match self {
            Prim::I8 => f64::from(i8::from_le_bytes(arr(b)?)),
            Prim::U8 | Prim::Bool | Prim::Char => f64::from(*b.first()?),
            Prim::I16 => f64::from(i16::from_le_bytes(arr(b)?)),
            Prim::U16 => f64::from(u16::from_le_bytes(arr(b)?)),
            Prim::I32 => f64::from(i32::from_le_bytes(arr(b)?)),
            Prim::U32 => f64::from(u32::from_le_bytes(arr(b)?)),
            Prim::I64 => i64::from_le_bytes(arr(b)?) as f64,
            Prim::U64 => u64::from_le_bytes(arr(b)?) as f64,
            Prim::F32 => f64::from(f32::from_le_bytes(arr(b)?)),
            Prim::F64 => f64::from_le_bytes(arr(b)?),
        })
    }
}

/// A format as written: (type, array length, field name) per field.
#[derive(Debug, Clone)]
struct RawFormat {
    fields: Vec<(String, Option<usize>, String)>,
}

/// A primitive field of a flattened format: `name`, `name[i]` or `outer.inner[i]`.
#[derive(Debug, Clone)]
struct FlatField {
    name: String,
    prim: Prim,
    offset: usize,
}

/// A format flattened to primitive fields at offsets.
#[derive(Debug, Clone, Default)]
struct Flat {
    fields: Vec<FlatField>,
    size: usize,
    /// Bytes of trailing padding fields (the logger may leave them out).
    tail_padding: usize,
}

fn parse_format(text: &str) -> Result<(String, RawFormat), String> {
    let (name, rest) = text
        .split_once(':')
        .ok_or_else(|| format!("format '{}' has no ':'", clip(text)))?;
    let mut fields = Vec::new();
    for f in rest.split(';').filter(|f| !f.is_empty()) {
        let (ty, fname) = f
            .split_once(' ')
            .ok_or_else(|| format!("field '{}' of format '{}' has no type", clip(f), clip(name)))?;
        let (base, len) = match ty.split_once('[') {
            Some((b, n)) => {
                let n: usize = n
                    .strip_suffix(']')
                    .and_then(|n| n.parse().ok())
                    .filter(|&n| n <= MAX_PAYLOAD)
                    .ok_or_else(|| format!("bad array type '{}' in '{}'", clip(ty), clip(name)))?;
                (b, Some(n))
            }
            None => (ty, None),
        };
        fields.push((base.to_string(), len, fname.to_string()));
    }
    Ok((name.to_string(), RawFormat { fields }))
}

fn clip(s: &str) -> String {
    s.chars().take(60).collect()
}

/// Flattened formats by name: each is flattened once (a format used by many fields or
/// subscriptions is not expanded again each time).
type Memo = BTreeMap<String, Rc<Flat>>;

/// Flattens `name` (depth counts the nesting). Sizes are bounded by what one message can
/// carry and a nested format must have a size, so the flat field list (and the work) is
/// bounded by 65 535 fields per format.
fn flatten(
    name: &str,
    formats: &BTreeMap<String, RawFormat>,
    depth: usize,
    memo: &mut Memo,
) -> Result<Rc<Flat>, String> {
    if let Some(f) = memo.get(name) {
        return Ok(f.clone());
    }
    if depth > MAX_DEPTH {
        return Err(format!(
            "format '{}' nests deeper than {MAX_DEPTH}",
            clip(name)
        ));
    }
    let raw = formats
        .get(name)
        .ok_or_else(|| format!("no format '{}'", clip(name)))?;
    let mut flat = Flat::default();
    for (ty, len, fname) in &raw.fields {
        let padding = fname.starts_with("_padding");
        let count = len.unwrap_or(1);
        let start = flat.size;
        let mut inner_tail = 0;
        match Prim::parse(ty) {
            Some(p) => {
                let bytes = count
                    .checked_mul(p.size())
                    .filter(|&b| b <= MAX_PAYLOAD)
                    .ok_or_else(|| format!("field '{}' is too large", clip(fname)))?;
                if !padding && p != Prim::Char {
                    for i in 0..count {
                        let n = match len {
                            Some(_) => format!("{fname}[{i}]"),
                            None => fname.clone(),
                        };
                        let offset = start + i * p.size();
                        flat.fields.push(FlatField {
                            name: n,
                            prim: p,
                            offset,
                        });
                    }
                }
                flat.size += bytes;
            }
            None => {
                let inner = flatten(ty, formats, depth + 1, memo)?;
                if inner.size == 0 {
                    return Err(format!("nested format '{}' has no size", clip(ty)));
                }
                count
                    .checked_mul(inner.size)
                    .filter(|&b| b <= MAX_PAYLOAD)
                    .ok_or_else(|| format!("field '{}' is too large", clip(fname)))?;
                for i in 0..count {
                    let prefix = match len {
                        Some(_) => format!("{fname}[{i}]."),
                        None => format!("{fname}."),
                    };
                    let base = start + i * inner.size;
                    flat.fields.extend(inner.fields.iter().map(|f| FlatField {
                        name: format!("{prefix}{}", f.name),
                        prim: f.prim,
                        offset: base + f.offset,
                    }));
                }
                flat.size += count * inner.size;
                inner_tail = if count > 0 { inner.tail_padding } else { 0 };
            }
        }
        if flat.size > MAX_PAYLOAD {
            return Err(format!("format '{}' is larger than a message", clip(name)));
        }
        flat.tail_padding = if padding {
            flat.tail_padding + (flat.size - start)
        } else {
            inner_tail
        };
    }
    let flat = Rc::new(flat);
    memo.insert(name.to_string(), flat.clone());
    Ok(flat)
}

/// A subscription being decoded: its size, and its timestamp and wanted fields only.
#[derive(Debug)]
struct Sub {
    key: (String, u8),
    size: usize,
    tail_padding: usize,
    timestamp: FlatField,
    wanted: Vec<FlatField>,
}

/// The decoder's state over one file.
#[derive(Debug, Default)]
struct State {
    formats: BTreeMap<String, RawFormat>,
    memo: Memo,
    subs: BTreeMap<u16, Option<Sub>>,
    out: Decoded,
    skipped: Skipped,
    dropped_keys: u64,
    dropout_ms: u64,
    multi: BTreeMap<String, String>,
}

/// Decodes a ULog held in memory; only the topics and fields of `want` are kept.
pub fn decode(bytes: &[u8], want: &Want) -> Result<Decoded, AplogError> {
    let err = |offset: usize, what: String| AplogError::Decode {
        format: FORMAT,
        offset: offset as u64,
        what,
    };
    if bytes.len() < HEADER_LEN || !is_ulog(bytes) {
        return Err(err(0, "not a ULog file (no ULog magic bytes)".into()));
    }
    let mut st = State::default();
    let version = bytes[7];
    st.out
        .info
        .insert("ulog_version".into(), version.to_string());
    // the segments still to read after the current one (appended data, if any)
    let mut rest = std::collections::VecDeque::new();
    let (mut pos, mut end) = (HEADER_LEN, bytes.len());
    let mut first = true;
    loop {
        let Some((typ, body, next)) = message(bytes, pos, end) else {
            if pos < end {
                st.skipped
                    .add("bytes of a partial message not read", (end - pos) as u64);
            }
            match rest.pop_front() {
                Some((s, e)) => (pos, end) = (s, e),
                None => break,
            }
            continue;
        };
        if first && typ == b'B' {
            rest = appended_segments(body, bytes.len())
                .map_err(|w| err(pos, w))?
                .into();
            if let Some((_, e)) = rest.pop_front() {
                end = e;
            }
        }
        first = false;
        st.message(typ, body, want).map_err(|w| err(pos, w))?;
        pos = next;
    }
    Ok(st.finish())
}

/// The message at `pos`: (type, payload, next offset), or None when it does not fit.
fn message(bytes: &[u8], pos: usize, end: usize) -> Option<(u8, &[u8], usize)> {
    let head = bytes.get(pos..pos + 3)?;
    let size = usize::from(u16::from_le_bytes([head[0], head[1]]));
    let next = pos + 3 + size;
    if next > end {
        return None;
    }
    Some((head[2], bytes.get(pos + 3..next)?, next))
}

/// The file's segments from the flag-bits message: the main data up to the first appended
/// offset, then each appended part (returned in reading order).
fn appended_segments(body: &[u8], len: usize) -> Result<Vec<(usize, usize)>, String> {
    if body.len() < 40 {
        return Err(format!(
            "flag-bits message of {} bytes (40 expected)",
            body.len()
        ));
    }
    let incompat = body[8];
    if incompat & !1 != 0 {
        return Err(format!("unknown incompatible flags {incompat:#04x}"));
    }
    let mut offsets: Vec<usize> = (0..3)
        .filter_map(|i| body.get(16 + 8 * i..24 + 8 * i))
        .filter_map(|b| b.try_into().ok().map(u64::from_le_bytes))
        .filter(|&o| o > 0)
        .map(|o| usize::try_from(o).unwrap_or(usize::MAX))
        .collect();
    if offsets.iter().any(|&o| o > len) || offsets.windows(2).any(|w| w[0] >= w[1]) {
        return Err(format!(
            "appended-data offsets {offsets:?} outside the file of {len} bytes"
        ));
    }
    let mut starts = vec![HEADER_LEN];
    starts.append(&mut offsets);
    let mut segs = Vec::new();
    for (i, &s) in starts.iter().enumerate() {
        segs.push((s, starts.get(i + 1).copied().unwrap_or(len)));
    }
    Ok(segs)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `key_len u8, key, value`: the key's "type name" split, and the value bytes.
fn key_value(b: &[u8]) -> Option<(String, String, &[u8])> {
    let n = usize::from(*b.first()?);
    let key = text(b.get(1..1 + n)?);
    let (ty, name) = key.split_once(' ')?;
    Some((ty.to_string(), name.to_string(), b.get(1 + n..)?))
}

fn value_text(ty: &str, v: &[u8]) -> String {
    if ty.starts_with("char") {
        return text(v).trim_end_matches('\0').to_string();
    }
    let base = ty.split('[').next().unwrap_or(ty);
    match Prim::parse(base).and_then(|p| p.read(v)) {
        Some(x) => format!("{x}"),
        None => format!("({} bytes)", v.len()),
    }
}

impl State {
    fn message(&mut self, typ: u8, b: &[u8], want: &Want) -> Result<(), String> {
        match typ {
            b'F' => {
                let (name, f) = parse_format(&text(b))?;
                self.formats.insert(name, f);
                self.memo.clear();
            }
            b'I' => match key_value(b) {
                Some((ty, name, v)) => {
                    let value = value_text(&ty, v);
                    self.out.put_info(name, value, &mut self.dropped_keys);
                }
                None => self.skipped.add("malformed info messages", 1),
            },
            b'M' => self.multi_info(b),
            b'P' => self.param(b),
            // parameter defaults (of the airframe, of the system): not the values in use
            b'Q' => {}
            b'A' => self.subscribe(b, want)?,
            b'R' => match b.get(..2) {
                Some(id) => {
                    self.subs.remove(&u16::from_le_bytes([id[0], id[1]]));
                }
                None => self.skipped.add("malformed remove messages", 1),
            },
            b'D' => self.data(b),
            // log text, sync and (later) flag bits carry nothing the mapping uses
            b'L' | b'C' | b'S' | b'B' => {}
            b'O' => match b.get(..2) {
                Some(d) => {
                    self.dropout_ms += u64::from(u16::from_le_bytes([d[0], d[1]]));
                    self.skipped.add("dropouts (the logger lost data)", 1);
                }
                None => self.skipped.add("malformed dropout messages", 1),
            },
            _ => self.skipped.add("messages of unknown type skipped", 1),
        }
        Ok(())
    }

    fn multi_info(&mut self, b: &[u8]) {
        let Some((_, name, v)) = b.get(1..).and_then(key_value) else {
            self.skipped.add("malformed multi-info messages", 1);
            return;
        };
        // continued values are appended (bounded by the number of keys kept)
        let continued = b.first() == Some(&1);
        let e = self.multi.entry(name).or_default();
        if !continued {
            e.clear();
        }
        if e.len() < (1 << 20) {
            e.push_str(&text(v));
        }
    }

    fn param(&mut self, b: &[u8]) {
        match key_value(b) {
            Some((ty, name, v)) => match Prim::parse(&ty).and_then(|p| p.read(v)) {
                Some(x) => self.out.put_param(name, x, &mut self.dropped_keys),
                None => self.skipped.add("parameters of unknown type", 1),
            },
            None => self.skipped.add("malformed parameter messages", 1),
        }
    }

    fn subscribe(&mut self, b: &[u8], want: &Want) -> Result<(), String> {
        let (Some(&multi), Some(id)) = (b.first(), b.get(1..3)) else {
            self.skipped.add("malformed subscription messages", 1);
            return Ok(());
        };
        let id = u16::from_le_bytes([id[0], id[1]]);
        let name = text(b.get(3..).unwrap_or_default());
        let Some(fields) = want.fields(&name) else {
            self.subs.insert(id, None);
            return Ok(());
        };
        let flat = flatten(&name, &self.formats, 0, &mut self.memo)?;
        let find = |n: &str| flat.fields.iter().find(|f| f.name == n).cloned();
        let Some(timestamp) = find("timestamp") else {
            self.skipped
                .add("subscriptions without a timestamp field", 1);
            self.subs.insert(id, None);
            return Ok(());
        };
        let wanted: Vec<FlatField> = fields.iter().filter_map(|f| find(f)).collect();
        let names: Vec<String> = wanted.iter().map(|f| f.name.clone()).collect();
        let key = (name, multi);
        let series = self.out.series.entry(key.clone()).or_default();
        if series.fields.is_empty() && series.t_us.is_empty() {
            series.fields = names.clone();
            series.values = vec![Vec::new(); wanted.len()];
        }
        if series.fields != names {
            return Err(format!(
                "topic '{}' subscribed twice with other fields",
                key.0
            ));
        }
        let sub = Sub {
            key,
            size: flat.size,
            tail_padding: flat.tail_padding,
            timestamp,
            wanted,
        };
        self.subs.insert(id, Some(sub));
        Ok(())
    }

    fn data(&mut self, b: &[u8]) {
        let Some(id) = b.get(..2) else {
            self.skipped.add("malformed data messages", 1);
            return;
        };
        let id = u16::from_le_bytes([id[0], id[1]]);
        let payload = &b[2..];
        let Some(sub) = self.subs.get(&id) else {
            self.skipped
                .add("data messages of an unknown subscription", 1);
            return;
        };
        let Some(sub) = sub else { return };
        let need = sub.size - sub.tail_padding;
        if payload.len() < need || payload.len() > sub.size {
            self.skipped
                .add("data messages not the size of their format", 1);
            return;
        }
        let read = |f: &FlatField| payload.get(f.offset..).and_then(|b| f.prim.read(b));
        let (Some(t), Some(values)) = (
            read(&sub.timestamp),
            sub.wanted.iter().map(read).collect::<Option<Vec<f64>>>(),
        ) else {
            self.skipped
                .add("data messages not the size of their format", 1);
            return;
        };
        let Some(series) = self.out.series.get_mut(&sub.key) else {
            return;
        };
        if series.t_us.len() >= super::MAX_SAMPLES {
            self.skipped.add(
                "samples of a topic beyond the most read (MAX_SAMPLES) not read",
                1,
            );
            return;
        }
        series.t_us.push(t as u64);
        for (col, v) in series.values.iter_mut().zip(values) {
            col.push(v);
        }
    }

    fn finish(mut self) -> Decoded {
        for (k, v) in std::mem::take(&mut self.multi) {
            self.out.put_info(k, v, &mut self.dropped_keys);
        }
        self.skipped.add(
            "info or parameter entries beyond the limit",
            self.dropped_keys,
        );
        self.skipped.add("ms of dropouts in all", self.dropout_ms);
        self.out.warnings = self.skipped.into_warnings(FORMAT);
        self.out
    }
}
