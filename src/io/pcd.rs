//! PCD v0.7 (Point Cloud Library) reader and writer: `ascii`, `binary` and
//! `binary_compressed` (LZF, column-major), any field order, `F`/`U`/`I` of
//! sizes 1/2/4/8, `COUNT` > 1 (only the first element of such a channel is
//! kept) and zero-count padding fields.
//!
//! Required fields: `x y z`. Optional: `intensity` (or `reflectivity`,
//! `reflectance`), `ring`, `time` (or `timestamp`, `t`). Non-finite and
//! all-zero points are dropped and counted (see [`crate::cloud::CloudBuilder`]).
//! Bytes beyond the declared points are tolerated and reported: real files
//! carry them (SUSTechPOINTS has 3,848 trailing bytes).

use super::error::{read_bytes, write_bytes, ParseError, Result};
use crate::cloud::{CloudBuilder, DropCounts, PointCloud};
use std::path::Path;

/// How a PCD file stores its points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    Ascii,
    Binary,
    BinaryCompressed,
}

impl PcdEncoding {
    fn keyword(self) -> &'static str {
        match self {
            PcdEncoding::Ascii => "ascii",
            PcdEncoding::Binary => "binary",
            PcdEncoding::BinaryCompressed => "binary_compressed",
        }
    }
}

/// A decoded PCD file.
#[derive(Debug, Clone)]
pub struct PcdData {
    pub cloud: PointCloud,
    pub drops: DropCounts,
    pub encoding: PcdEncoding,
    /// Points the header declares (before dropping invalid ones).
    pub declared_points: usize,
    /// Bytes after the last declared point (binary encodings only).
    pub trailing_bytes: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ScalarType {
    Float,
    Unsigned,
    Signed,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    kind: ScalarType,
    size: usize,
    count: usize,
    /// Byte offset inside a binary record.
    offset: usize,
}

impl Field {
    fn bytes(&self) -> usize {
        self.size * self.count
    }
}

#[derive(Debug)]
struct Header {
    fields: Vec<Field>,
    points: usize,
    encoding: PcdEncoding,
    /// Byte offset where the data section starts.
    data_offset: usize,
    /// 1-based line number of the first data line (ascii).
    data_line: usize,
}

impl Header {
    fn record_size(&self) -> usize {
        self.fields.iter().map(Field::bytes).sum()
    }
}

/// Indices of the channels the cloud keeps.
#[derive(Debug, Clone, Copy)]
struct Channels {
    xyz: [usize; 3],
    intensity: Option<usize>,
    ring: Option<usize>,
    time: Option<usize>,
    tag: Option<usize>,
}

impl Channels {
    fn resolve(fields: &[Field]) -> Result<Self, ParseError> {
        let find = |names: &[&str]| {
            names.iter().find_map(|n| fields.iter().position(|f| f.name.eq_ignore_ascii_case(n) && f.count > 0))
        };
        let mut xyz = [0; 3];
        for (slot, axis) in xyz.iter_mut().zip(["x", "y", "z"]) {
            let index = find(&[axis])
                .ok_or_else(|| ParseError::at_key("FIELDS", format!("required field `{axis}` is missing")))?;
            if fields[index].count != 1 {
                return Err(ParseError::at_key(
                    "COUNT",
                    format!("field `{axis}` must have COUNT 1, has {}", fields[index].count),
                ));
            }
            *slot = index;
        }
        Ok(Self {
            xyz,
            intensity: find(&["intensity", "reflectivity", "reflectance"]),
            ring: find(&["ring"]),
            time: find(&["time", "timestamp", "t"]),
            tag: find(&["tag"]),
        })
    }

    fn builder(&self, capacity: usize) -> CloudBuilder {
        let builder = CloudBuilder::new(capacity, self.intensity.is_some(), self.ring.is_some(), self.time.is_some());
        if self.tag.is_some() {
            builder.with_tag()
        } else {
            builder
        }
    }

    /// Feeds one point, given a way to read the first element of field `i`.
    fn push(&self, builder: &mut CloudBuilder, value: impl Fn(usize) -> f64) {
        let get = |index: Option<usize>| index.map_or(0.0, &value);
        builder.push_tagged(
            [value(self.xyz[0]), value(self.xyz[1]), value(self.xyz[2])],
            get(self.intensity),
            get(self.ring),
            get(self.time),
            get(self.tag).clamp(0.0, 255.0) as u8,
        );
    }
}

/// Reads and decodes a PCD file.
pub fn read_pcd(path: &Path) -> Result<PcdData> {
    let bytes = read_bytes(path)?;
    parse_pcd(&bytes).map_err(|e| e.in_path(path))
}

/// Decodes PCD bytes.
pub fn parse_pcd(bytes: &[u8]) -> Result<PcdData, ParseError> {
    let header = parse_header(bytes)?;
    let channels = Channels::resolve(&header.fields)?;
    let data = &bytes[header.data_offset..];
    let (cloud, drops, trailing_bytes) = match header.encoding {
        PcdEncoding::Ascii => {
            let (cloud, drops) = decode_ascii(&header, &channels, data)?;
            (cloud, drops, 0)
        }
        PcdEncoding::Binary => decode_binary(&header, &channels, data)?,
        PcdEncoding::BinaryCompressed => decode_compressed(&header, &channels, data)?,
    };
    Ok(PcdData { cloud, drops, encoding: header.encoding, declared_points: header.points, trailing_bytes })
}

fn parse_header(bytes: &[u8]) -> Result<Header, ParseError> {
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<(usize, Vec<usize>)> = None;
    let mut types: Option<(usize, Vec<ScalarType>)> = None;
    let mut counts: Option<(usize, Vec<usize>)> = None;
    let mut width: Option<usize> = None;
    let mut height: Option<usize> = None;
    let mut points: Option<usize> = None;
    let mut offset = 0;
    let mut line_number = 0;
    loop {
        if offset >= bytes.len() {
            return Err(ParseError::at_byte(
                offset,
                "end of file before the `DATA` header line (not a PCD file, or truncated header)",
            ));
        }
        let end = bytes[offset..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |p| offset + p);
        line_number += 1;
        let line = std::str::from_utf8(&bytes[offset..end])
            .map_err(|_| ParseError::at_line(line_number, "header line is not text (not a PCD file?)"))?
            .trim();
        offset = (end + 1).min(bytes.len());
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let values: Vec<&str> = words.collect();
        let at = |msg: String| ParseError::at_line(line_number, msg);
        let parse_list = |what: &str| -> Result<Vec<usize>, ParseError> {
            values
                .iter()
                .map(|v| v.parse::<usize>().map_err(|_| at(format!("{what}: `{v}` is not a non-negative integer"))))
                .collect()
        };
        let parse_one = |what: &str| -> Result<usize, ParseError> {
            match parse_list(what)?.as_slice() {
                [v] => Ok(*v),
                _ => Err(at(format!("{what} takes exactly one value"))),
            }
        };
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => names = Some(values.iter().map(|s| s.to_string()).collect()),
            "SIZE" => sizes = Some((line_number, parse_list("SIZE")?)),
            "COUNT" => counts = Some((line_number, parse_list("COUNT")?)),
            "TYPE" => {
                let parsed = values
                    .iter()
                    .map(|v| match *v {
                        "F" => Ok(ScalarType::Float),
                        "U" => Ok(ScalarType::Unsigned),
                        "I" => Ok(ScalarType::Signed),
                        other => Err(at(format!("TYPE `{other}` is not one of F, U, I"))),
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                types = Some((line_number, parsed));
            }
            "WIDTH" => width = Some(parse_one("WIDTH")?),
            "HEIGHT" => height = Some(parse_one("HEIGHT")?),
            "POINTS" => points = Some(parse_one("POINTS")?),
            "DATA" => {
                let encoding = match values.as_slice() {
                    ["ascii"] => PcdEncoding::Ascii,
                    ["binary"] => PcdEncoding::Binary,
                    ["binary_compressed"] => PcdEncoding::BinaryCompressed,
                    _ => {
                        return Err(at(format!(
                            "DATA `{}` is not ascii, binary or binary_compressed",
                            values.join(" ")
                        )))
                    }
                };
                let names = names.ok_or_else(|| ParseError::at_line(line_number, "no FIELDS line before DATA"))?;
                let fields = build_fields(names, sizes, types, counts)?;
                let points = match (points, width, height) {
                    (Some(p), Some(w), Some(h)) if p != w * h => {
                        return Err(ParseError::at_key(
                            "POINTS",
                            format!("POINTS {p} disagrees with WIDTH×HEIGHT = {w}×{h}"),
                        ))
                    }
                    (Some(p), _, _) => p,
                    (None, Some(w), h) => w * h.unwrap_or(1),
                    (None, None, _) => {
                        return Err(ParseError::at_line(line_number, "neither POINTS nor WIDTH given before DATA"))
                    }
                };
                return Ok(Header { fields, points, encoding, data_offset: offset, data_line: line_number + 1 });
            }
            other => return Err(at(format!("unknown header keyword `{other}`"))),
        }
    }
}

fn build_fields(
    names: Vec<String>,
    sizes: Option<(usize, Vec<usize>)>,
    types: Option<(usize, Vec<ScalarType>)>,
    counts: Option<(usize, Vec<usize>)>,
) -> Result<Vec<Field>, ParseError> {
    let n = names.len();
    let (size_line, sizes) = sizes.ok_or_else(|| ParseError::at_key("SIZE", "missing"))?;
    let (type_line, types) = types.ok_or_else(|| ParseError::at_key("TYPE", "missing"))?;
    let (count_line, counts) = counts.unwrap_or((0, vec![1; n]));
    for (line, what, len) in
        [(size_line, "SIZE", sizes.len()), (type_line, "TYPE", types.len()), (count_line, "COUNT", counts.len())]
    {
        if len != n {
            return Err(ParseError::at_line(line, format!("{what} has {len} entries but FIELDS has {n}")));
        }
    }
    let mut offset = 0;
    let mut fields = Vec::with_capacity(n);
    for (((name, size), kind), count) in names.into_iter().zip(sizes).zip(types).zip(counts) {
        let valid = match kind {
            ScalarType::Float => matches!(size, 4 | 8),
            ScalarType::Unsigned | ScalarType::Signed => matches!(size, 1 | 2 | 4 | 8),
        };
        if !valid {
            return Err(ParseError::at_line(size_line, format!("field `{name}`: SIZE {size} is invalid for its TYPE")));
        }
        fields.push(Field { name, kind, size, count, offset });
        offset += size * count;
    }
    Ok(fields)
}

/// Reads one little-endian scalar; `bytes` has exactly `size` bytes.
fn scalar(bytes: &[u8], kind: ScalarType, size: usize) -> f64 {
    let mut buf = [0u8; 8];
    buf[..size].copy_from_slice(&bytes[..size]);
    match (kind, size) {
        (ScalarType::Float, 4) => f32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
        (ScalarType::Float, _) => f64::from_le_bytes(buf),
        (ScalarType::Unsigned, _) => u64::from_le_bytes(buf) as f64,
        (ScalarType::Signed, _) => {
            let shift = 64 - 8 * size as u32;
            ((i64::from_le_bytes(buf) << shift) >> shift) as f64
        }
    }
}

fn decode_binary(
    header: &Header,
    channels: &Channels,
    data: &[u8],
) -> Result<(PointCloud, DropCounts, usize), ParseError> {
    let record = header.record_size();
    let needed = record * header.points;
    if data.len() < needed {
        return Err(ParseError::at_byte(
            header.data_offset + data.len(),
            format!(
                "truncated binary data: {} points of {record} B need {needed} B, the file holds {} B",
                header.points,
                data.len()
            ),
        ));
    }
    let mut builder = channels.builder(header.points);
    for row in data[..needed].chunks_exact(record.max(1)).take(header.points) {
        channels.push(&mut builder, |i| {
            let f = &header.fields[i];
            scalar(&row[f.offset..], f.kind, f.size)
        });
    }
    let (cloud, drops) = builder.finish();
    Ok((cloud, drops, data.len() - needed))
}

fn decode_compressed(
    header: &Header,
    channels: &Channels,
    data: &[u8],
) -> Result<(PointCloud, DropCounts, usize), ParseError> {
    let base = header.data_offset;
    if data.len() < 8 {
        return Err(ParseError::at_byte(
            base + data.len(),
            "truncated binary_compressed data: missing the 8-byte size header",
        ));
    }
    let compressed_size = u32::from_le_bytes([data[0], data[1], data[2], data[3]]) as usize;
    let raw_size = u32::from_le_bytes([data[4], data[5], data[6], data[7]]) as usize;
    let needed = header.record_size() * header.points;
    if raw_size != needed {
        return Err(ParseError::at_byte(
            base + 4,
            format!(
                "uncompressed size {raw_size} B disagrees with the header's {} points of {} B ({needed} B)",
                header.points,
                header.record_size()
            ),
        ));
    }
    let payload = &data[8..];
    if payload.len() < compressed_size {
        return Err(ParseError::at_byte(
            base + data.len(),
            format!("truncated binary_compressed data: {compressed_size} B declared, {} B present", payload.len()),
        ));
    }
    let raw = if raw_size == 0 {
        Vec::new()
    } else {
        lzf::decompress(&payload[..compressed_size], raw_size)
            .map_err(|e| ParseError::at_byte(base + 8, format!("corrupt LZF data: {e:?}")))?
    };
    if raw.len() != raw_size {
        return Err(ParseError::at_byte(
            base + 8,
            format!("LZF data decompressed to {} B, expected {raw_size} B", raw.len()),
        ));
    }
    // Column-major: field j occupies `points × bytes_j` starting at `points × offset_j`.
    let n = header.points;
    let mut builder = channels.builder(n);
    for p in 0..n {
        channels.push(&mut builder, |i| {
            let f = &header.fields[i];
            let start = n * f.offset + p * f.bytes();
            scalar(&raw[start..], f.kind, f.size)
        });
    }
    let (cloud, drops) = builder.finish();
    Ok((cloud, drops, payload.len() - compressed_size))
}

fn decode_ascii(header: &Header, channels: &Channels, data: &[u8]) -> Result<(PointCloud, DropCounts), ParseError> {
    let text = std::str::from_utf8(data)
        .map_err(|e| ParseError::at_byte(header.data_offset + e.valid_up_to(), "ascii data is not text"))?;
    let expected_tokens: usize = header.fields.iter().map(|f| f.count).sum();
    // First token index of each field.
    let starts: Vec<usize> = header
        .fields
        .iter()
        .scan(0, |acc, f| {
            let start = *acc;
            *acc += f.count;
            Some(start)
        })
        .collect();
    let mut builder = channels.builder(header.points);
    let mut seen = 0;
    let mut tokens: Vec<f64> = Vec::with_capacity(expected_tokens);
    for (i, line) in text.lines().enumerate() {
        let line_number = header.data_line + i;
        if line.trim().is_empty() {
            continue;
        }
        if seen == header.points {
            return Err(ParseError::at_line(
                line_number,
                format!("more data lines than the {} points the header declares", header.points),
            ));
        }
        tokens.clear();
        for token in line.split_whitespace() {
            let value = token
                .parse::<f64>()
                .map_err(|_| ParseError::at_line(line_number, format!("`{token}` is not a number")))?;
            tokens.push(value);
        }
        if tokens.len() != expected_tokens {
            return Err(ParseError::at_line(
                line_number,
                format!("{} values, expected {expected_tokens}", tokens.len()),
            ));
        }
        channels.push(&mut builder, |f| tokens[starts[f]]);
        seen += 1;
    }
    if seen != header.points {
        return Err(ParseError::at_line(
            header.data_line + text.lines().count(),
            format!("truncated ascii data: {seen} of {} declared points", header.points),
        ));
    }
    Ok(builder.finish())
}

/// Encodes a cloud as PCD v0.7 with fields `x y z intensity [ring] [time] [tag]`
/// (F4 F4 F4 F4 U2 F8; intensity 0 when the cloud has none).
pub fn encode_pcd(cloud: &PointCloud, encoding: PcdEncoding) -> Vec<u8> {
    let n = cloud.len();
    let mut names = vec!["x", "y", "z", "intensity"];
    let mut sizes = vec!["4", "4", "4", "4"];
    let mut types = vec!["F", "F", "F", "F"];
    if cloud.ring.is_some() {
        names.push("ring");
        sizes.push("2");
        types.push("U");
    }
    if cloud.time.is_some() {
        names.push("time");
        sizes.push("8");
        types.push("F");
    }
    if cloud.tag.is_some() {
        names.push("tag");
        sizes.push("1");
        types.push("U");
    }
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {}\n",
        names.join(" "),
        sizes.join(" "),
        types.join(" "),
        vec!["1"; names.len()].join(" "),
        encoding.keyword()
    )
    .into_bytes();
    // Columns as little-endian bytes, in field order.
    let mut columns: Vec<Vec<u8>> = vec![
        cloud.points.iter().flat_map(|p| p.x.to_le_bytes()).collect(),
        cloud.points.iter().flat_map(|p| p.y.to_le_bytes()).collect(),
        cloud.points.iter().flat_map(|p| p.z.to_le_bytes()).collect(),
        (0..n).flat_map(|i| cloud.intensity_at(i).to_le_bytes()).collect(),
    ];
    if let Some(ring) = &cloud.ring {
        columns.push(ring.iter().flat_map(|r| r.to_le_bytes()).collect());
    }
    if let Some(time) = &cloud.time {
        columns.push(time.iter().flat_map(|t| t.to_le_bytes()).collect());
    }
    if let Some(tag) = &cloud.tag {
        columns.push(tag.clone());
    }
    match encoding {
        PcdEncoding::Ascii => {
            use std::fmt::Write;
            let mut text = String::new();
            for i in 0..n {
                let p = cloud.points[i];
                let _ = write!(text, "{} {} {} {}", p.x, p.y, p.z, cloud.intensity_at(i));
                if let Some(ring) = &cloud.ring {
                    let _ = write!(text, " {}", ring[i]);
                }
                if let Some(time) = &cloud.time {
                    let _ = write!(text, " {}", time[i]);
                }
                if let Some(tag) = &cloud.tag {
                    let _ = write!(text, " {}", tag[i]);
                }
                text.push('\n');
            }
            out.extend_from_slice(text.as_bytes());
        }
        PcdEncoding::Binary => {
            let widths: Vec<usize> = columns.iter().map(|c| c.len().checked_div(n).unwrap_or(0)).collect();
            for i in 0..n {
                for (column, w) in columns.iter().zip(&widths) {
                    out.extend_from_slice(&column[i * w..(i + 1) * w]);
                }
            }
        }
        PcdEncoding::BinaryCompressed => {
            let raw: Vec<u8> = columns.concat();
            let compressed = lzf::compress(&raw).unwrap_or_else(|_| lzf_literals(&raw));
            out.extend_from_slice(&(compressed.len() as u32).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            out.extend_from_slice(&compressed);
        }
    }
    out
}

/// A valid LZF stream made only of literal runs (≤ 32 bytes each, one control
/// byte `len − 1` before each). The `lzf` crate refuses input it cannot shrink,
/// but `binary_compressed` has no uncompressed variant, so this is the fallback.
fn lzf_literals(raw: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(raw.len() + raw.len() / 32 + 1);
    for chunk in raw.chunks(32) {
        out.push((chunk.len() - 1) as u8);
        out.extend_from_slice(chunk);
    }
    out
}

/// Writes a cloud as a PCD file.
pub fn write_pcd(path: &Path, cloud: &PointCloud, encoding: PcdEncoding) -> Result<()> {
    write_bytes(path, &encode_pcd(cloud, encoding))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::error::Location;
    use nalgebra::Point3;

    fn sample_cloud() -> PointCloud {
        PointCloud {
            points: vec![Point3::new(1.0, -2.0, 0.5), Point3::new(10.25, 3.5, -1.0), Point3::new(-4.0, 0.125, 2.0)],
            intensity: Some(vec![12.0, 255.0, 0.5]),
            ring: Some(vec![0, 63, 7]),
            time: Some(vec![0.0, 0.05, 0.099]),
            tag: Some(vec![0, 0x12, 0xFF]),
        }
    }

    #[test]
    fn round_trips_every_encoding() {
        for encoding in [PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed] {
            let decoded = parse_pcd(&encode_pcd(&sample_cloud(), encoding)).unwrap();
            assert_eq!(decoded.cloud, sample_cloud(), "{encoding:?}");
            assert_eq!(decoded.encoding, encoding);
            assert_eq!(decoded.drops.total(), 0);
        }
    }

    #[test]
    fn round_trips_compressible_cloud_through_lzf() {
        let cloud = PointCloud {
            points: vec![Point3::new(1.0, 1.0, 1.0); 500],
            intensity: Some(vec![3.0; 500]),
            ..Default::default()
        };
        let bytes = encode_pcd(&cloud, PcdEncoding::BinaryCompressed);
        assert!(bytes.len() < 500 * 16, "LZF should shrink repeated points");
        assert_eq!(parse_pcd(&bytes).unwrap().cloud, cloud);
    }

    #[test]
    fn reads_any_field_order_types_counts_and_padding() {
        // intensity u8, padding `_` of 3 bytes, z/x/y as f64/f32/i16-less mix, ring u16.
        let header = "VERSION 0.7\nFIELDS intensity _ z x y ring\nSIZE 1 1 8 4 4 2\nTYPE U U F F F U\nCOUNT 1 3 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n";
        let mut bytes = header.as_bytes().to_vec();
        for (i, x, y, z, r) in [(200u8, 1.5f32, -2.5f32, 3.25f64, 5u16), (7, 0.0, 0.0, 0.0, 1)] {
            bytes.push(i);
            bytes.extend_from_slice(&[9, 9, 9]);
            bytes.extend_from_slice(&z.to_le_bytes());
            bytes.extend_from_slice(&x.to_le_bytes());
            bytes.extend_from_slice(&y.to_le_bytes());
            bytes.extend_from_slice(&r.to_le_bytes());
        }
        let d = parse_pcd(&bytes).unwrap();
        assert_eq!(d.cloud.points, vec![Point3::new(1.5, -2.5, 3.25)]);
        assert_eq!(d.cloud.intensity, Some(vec![200.0]));
        assert_eq!(d.cloud.ring, Some(vec![5]));
        assert_eq!(d.drops.zero, 1, "the all-zero point is dropped and counted");
    }

    #[test]
    fn reads_signed_integers_and_multi_count_channels() {
        let text = "FIELDS x y z intensity\nSIZE 2 2 2 4\nTYPE I I I F\nCOUNT 1 1 1 2\nPOINTS 1\nDATA binary\n";
        let mut bytes = text.as_bytes().to_vec();
        for v in [-3i16, 4, -5] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&9.0f32.to_le_bytes());
        bytes.extend_from_slice(&1.0f32.to_le_bytes());
        let d = parse_pcd(&bytes).unwrap();
        assert_eq!(d.cloud.points, vec![Point3::new(-3.0, 4.0, -5.0)]);
        assert_eq!(d.cloud.intensity, Some(vec![9.0]), "first element of a COUNT 2 channel");
    }

    #[test]
    fn ascii_drops_nan_points_and_counts_them() {
        let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 3\nDATA ascii\n1 2 3\nnan nan nan\n0 0 0\n";
        let d = parse_pcd(text.as_bytes()).unwrap();
        assert_eq!(d.cloud.len(), 1);
        assert_eq!(d.cloud.intensity, None);
        assert_eq!(d.drops, DropCounts { non_finite: 1, zero: 1 });
    }

    #[test]
    fn tolerates_and_reports_trailing_bytes() {
        let mut bytes = encode_pcd(&sample_cloud(), PcdEncoding::Binary);
        bytes.extend_from_slice(&[0xAB; 17]);
        assert_eq!(parse_pcd(&bytes).unwrap().trailing_bytes, 17);
    }

    fn error_of(bytes: &[u8]) -> ParseError {
        parse_pcd(bytes).expect_err("malformed input must be rejected")
    }

    #[test]
    fn rejects_truncated_binary_with_offset() {
        let bytes = encode_pcd(&sample_cloud(), PcdEncoding::Binary);
        let cut = bytes.len() - 5;
        let e = error_of(&bytes[..cut]);
        assert_eq!(e.location, Location::Byte(cut));
        assert!(e.message.contains("truncated"), "{e}");
    }

    #[test]
    fn rejects_truncated_and_corrupt_compressed_data() {
        let bytes = encode_pcd(&sample_cloud(), PcdEncoding::BinaryCompressed);
        assert!(error_of(&bytes[..bytes.len() - 3]).message.contains("truncated"));
        // Corrupt the LZF stream: a back-reference before the start of output.
        let data_at = bytes.windows(23).position(|w| w == b"DATA binary_compressed\n").unwrap() + 23;
        let mut corrupt = bytes.clone();
        corrupt[data_at + 8] = 0xE0;
        corrupt[data_at + 9] = 0xFF;
        let e = error_of(&corrupt);
        assert_eq!(e.location, Location::Byte(data_at + 8));
        // Wrong uncompressed size.
        let mut wrong = bytes.clone();
        wrong[data_at + 4] ^= 1;
        assert!(error_of(&wrong).message.contains("uncompressed size"));
    }

    #[test]
    fn rejects_truncated_ascii_with_line() {
        let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 3\nDATA ascii\n1 2 3\n4 5 6\n";
        let e = error_of(text.as_bytes());
        assert!(e.message.contains("2 of 3"), "{e}");
        let bad = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 two 3\n";
        let e = error_of(bad.as_bytes());
        assert_eq!(e.location, Location::Line(6));
        assert!(e.message.contains("`two`"));
        let short = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2\n";
        assert!(error_of(short.as_bytes()).message.contains("2 values, expected 3"));
    }

    #[test]
    fn rejects_garbage_and_bad_headers() {
        assert!(error_of(b"").message.contains("DATA"));
        assert!(error_of(&[0xff, 0xfe, 0x00, 0x12, b'\n']).message.contains("not text"));
        assert!(error_of(b"hello world\n").message.contains("unknown header keyword"));
        let cases = [
            ("FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA binary\n", "`z` is missing"),
            ("FIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA binary\n", "SIZE has 2 entries"),
            ("FIELDS x y z\nSIZE 4 4 3\nTYPE F F F\nPOINTS 1\nDATA binary\n", "SIZE 3 is invalid"),
            ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nPOINTS 1\nDATA binary\n", "TYPE `Q`"),
            ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA binary\n", "disagrees"),
            ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA zip\n", "DATA `zip`"),
            ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS one\nDATA binary\n", "`one`"),
            ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 2 1\nPOINTS 1\nDATA binary\n", "COUNT 1"),
        ];
        for (text, expected) in cases {
            let e = error_of(text.as_bytes());
            assert!(e.to_string().contains(expected), "{text:?}: got `{e}`, wanted `{expected}`");
        }
    }

    #[test]
    fn file_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.pcd");
        std::fs::write(&path, b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2\nDATA binary\n1234").unwrap();
        let message = read_pcd(&path).unwrap_err().to_string();
        assert!(message.contains("broken.pcd") && message.contains("truncated"), "{message}");
        let missing = read_pcd(&dir.path().join("absent.pcd")).unwrap_err().to_string();
        assert!(missing.contains("absent.pcd"), "{missing}");
    }
}
