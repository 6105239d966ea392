//! LiDAR point clouds: KITTI velodyne `.bin` and PCD (ascii, binary, binary_compressed).
//!
//! A KITTI `.bin` is a flat array of little-endian float32 `x, y, z, reflectance` (16 bytes per
//! point). PCD follows the PCL file-format spec (v0.7): a text header (`FIELDS`, `SIZE`,
//! `TYPE`, `COUNT`, `WIDTH`, `HEIGHT`, `POINTS`, `DATA`) then ascii rows or packed binary
//! records, or `binary_compressed` (LZF, [`super::lzf`], fields stored one after another).
//! Fields `x`, `y`, `z` are required; `intensity` (or `reflectance`, `i`) is read when present, else 0.

use std::path::Path;

use super::{read_bytes, Place, SensorError};

/// Largest accepted `COUNT` of one PCD field (bounds the record size of hostile headers).
const MAX_COUNT: usize = 4096;

/// A point cloud in the sensor frame, metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Points `[x, y, z]` in metres.
    pub xyz: Vec<[f32; 3]>,
    /// Per-point intensity / reflectance (0 when the file has none).
    pub intensity: Vec<f32>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    /// Whether the cloud holds no points.
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}

/// Reads a KITTI velodyne `.bin` file.
pub fn read_kitti_bin(path: &Path) -> Result<PointCloud, SensorError> {
    parse_kitti_bin(&read_bytes(path)?, path)
}

/// Parses KITTI velodyne bytes; `path` is used in errors only.
pub fn parse_kitti_bin(bytes: &[u8], path: &Path) -> Result<PointCloud, SensorError> {
    if !bytes.len().is_multiple_of(16) {
        let off = (bytes.len() / 16 * 16) as u64;
        return Err(SensorError::malformed(
            "kitti velodyne",
            path,
            Place::Offset(off),
            "16-byte records (4 × float32)",
            format!("{} trailing bytes", bytes.len() % 16),
        ));
    }
    let n = bytes.len() / 16;
    let mut cloud = PointCloud {
        xyz: Vec::with_capacity(n),
        intensity: Vec::with_capacity(n),
    };
    for rec in bytes.chunks_exact(16) {
        let f = |i: usize| f32::from_le_bytes([rec[i], rec[i + 1], rec[i + 2], rec[i + 3]]);
        cloud.xyz.push([f(0), f(4), f(8)]);
        cloud.intensity.push(f(12));
    }
    Ok(cloud)
}

/// Writes a cloud as KITTI velodyne bytes (for tests and conversions).
pub fn to_kitti_bin(cloud: &PointCloud) -> Vec<u8> {
    let mut out = Vec::with_capacity(cloud.len() * 16);
    for (p, i) in cloud.xyz.iter().zip(&cloud.intensity) {
        for v in [p[0], p[1], p[2], *i] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Ty {
    F,
    I,
    U,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    ty: Ty,
    count: usize,
}

/// The header of a PCD file.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdHeader {
    /// Field names in order.
    pub fields: Vec<String>,
    /// Declared number of points.
    pub points: usize,
    /// `ascii`, `binary` or `binary_compressed`.
    pub data: String,
}

/// Reads a PCD file.
pub fn read_pcd(path: &Path) -> Result<(PcdHeader, PointCloud), SensorError> {
    parse_pcd(&read_bytes(path)?, path)
}

/// Parses PCD bytes; `path` is used in errors only.
pub fn parse_pcd(bytes: &[u8], path: &Path) -> Result<(PcdHeader, PointCloud), SensorError> {
    const F: &str = "pcd";
    let err =
        |place: Place, exp: &str, found: &str| SensorError::malformed(F, path, place, exp, found);
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut names: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<Ty> = Vec::new();
    let mut counts: Vec<usize> = Vec::new();
    let (mut width, mut height, mut points): (Option<usize>, Option<usize>, Option<usize>) =
        (None, None, None);
    let data;
    loop {
        if pos >= bytes.len() {
            return Err(err(
                Place::Line(line_no + 1),
                "a `DATA ascii|binary|binary_compressed` header line",
                "end of file",
            ));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| pos + e);
        let line_bytes = &bytes[pos..end];
        pos = (end + 1).min(bytes.len());
        line_no += 1;
        let line = std::str::from_utf8(line_bytes)
            .map_err(|_| {
                err(
                    Place::Line(line_no),
                    "an ASCII header line",
                    "invalid bytes",
                )
            })?
            .trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut toks = line.split_whitespace();
        let key = toks.next().unwrap_or("");
        let rest: Vec<&str> = toks.collect();
        let ints = |what: &str| -> Result<Vec<usize>, SensorError> {
            rest.iter()
                .map(|t| {
                    t.parse::<usize>().map_err(|_| {
                        err(Place::Line(line_no), &format!("integers after `{what}`"), t)
                    })
                })
                .collect()
        };
        let one = |what: &str| -> Result<usize, SensorError> {
            match ints(what)?.as_slice() {
                [v] => Ok(*v),
                _ => Err(err(
                    Place::Line(line_no),
                    &format!("one integer after `{what}`"),
                    line,
                )),
            }
        };
        match key {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => names = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = ints("SIZE")?,
            "COUNT" => counts = ints("COUNT")?,
            "TYPE" => {
                types = rest
                    .iter()
                    .map(|t| match *t {
                        "F" => Ok(Ty::F),
                        "I" => Ok(Ty::I),
                        "U" => Ok(Ty::U),
                        _ => Err(err(Place::Line(line_no), "types `F`, `I` or `U`", t)),
                    })
                    .collect::<Result<_, _>>()?
            }
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "POINTS" => points = Some(one("POINTS")?),
            "DATA" => {
                data = rest.first().copied().unwrap_or("").to_string();
                break;
            }
            _ => return Err(err(Place::Line(line_no), "a PCD header keyword", key)),
        }
    }
    let header_line = line_no;
    if names.is_empty() {
        return Err(err(Place::File, "a `FIELDS` header line", "none"));
    }
    if counts.is_empty() {
        counts = vec![1; names.len()];
    }
    if sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
        return Err(err(
            Place::File,
            &format!(
                "`SIZE`, `TYPE` and `COUNT` with {} entries like `FIELDS`",
                names.len()
            ),
            &format!("{}, {} and {}", sizes.len(), types.len(), counts.len()),
        ));
    }
    let mut fields = Vec::new();
    for i in 0..names.len() {
        let ok = match types[i] {
            Ty::F => matches!(sizes[i], 4 | 8),
            Ty::I | Ty::U => matches!(sizes[i], 1 | 2 | 4 | 8),
        };
        if !ok || counts[i] == 0 || counts[i] > MAX_COUNT {
            return Err(err(
                Place::File,
                "a valid size for each field type (F 4/8, I/U 1/2/4/8) and COUNT 1 to 4096",
                &names[i],
            ));
        }
        fields.push(Field {
            name: names[i].clone(),
            size: sizes[i],
            ty: types[i],
            count: counts[i],
        });
    }
    let n = match (points, width, height) {
        (Some(p), _, _) => p,
        (None, Some(w), Some(h)) => w.saturating_mul(h),
        _ => {
            return Err(err(
                Place::File,
                "a `POINTS` or `WIDTH`/`HEIGHT` header line",
                "none",
            ))
        }
    };
    if let (Some(w), Some(h)) = (width, height) {
        if w.checked_mul(h) != Some(n) {
            return Err(err(
                Place::File,
                &format!("WIDTH × HEIGHT = POINTS ({n})"),
                &format!("{w} × {h}"),
            ));
        }
    }
    // column offsets of x, y, z, intensity (first element of each)
    let mut col = Vec::new();
    let mut off = 0usize;
    for f in &fields {
        col.push(off);
        off += f.size * f.count;
    }
    let stride = off;
    let find = |names: &[&str]| fields.iter().position(|f| names.contains(&f.name.as_str()));
    let (Some(ix), Some(iy), Some(iz)) = (find(&["x"]), find(&["y"]), find(&["z"])) else {
        return Err(err(
            Place::File,
            "fields `x`, `y` and `z`",
            &names.join(" "),
        ));
    };
    let ii = find(&["intensity", "reflectance", "i"]);
    let header = PcdHeader {
        fields: names.clone(),
        points: n,
        data: data.clone(),
    };
    let mut cloud = PointCloud {
        xyz: Vec::with_capacity(n.min(bytes.len())),
        intensity: Vec::with_capacity(n.min(bytes.len())),
    };
    match data.as_str() {
        "ascii" => {
            let text = std::str::from_utf8(&bytes[pos..]).map_err(|e| {
                err(
                    Place::Offset((pos + e.valid_up_to()) as u64),
                    "ASCII point rows",
                    "invalid bytes",
                )
            })?;
            // element index of each field's first value within a row
            let mut elem = Vec::new();
            let mut e = 0usize;
            for f in &fields {
                elem.push(e);
                e += f.count;
            }
            let per_row = e;
            let mut vals = Vec::with_capacity(per_row.min(1024));
            for (k, line) in text.lines().enumerate() {
                let ln = header_line + k + 1;
                if line.trim().is_empty() {
                    continue;
                }
                if cloud.len() == n {
                    return Err(err(
                        Place::Line(ln),
                        &format!("{n} points as declared"),
                        "more rows",
                    ));
                }
                vals.clear();
                for tok in line.split_whitespace() {
                    let v = tok
                        .parse::<f64>()
                        .map_err(|_| err(Place::Line(ln), "a number", tok))?;
                    vals.push(v);
                }
                if vals.len() != per_row {
                    return Err(err(
                        Place::Line(ln),
                        &format!("{per_row} values per row"),
                        &format!("{} values", vals.len()),
                    ));
                }
                cloud.xyz.push([
                    vals[elem[ix]] as f32,
                    vals[elem[iy]] as f32,
                    vals[elem[iz]] as f32,
                ]);
                cloud
                    .intensity
                    .push(ii.map_or(0.0, |i| vals[elem[i]] as f32));
            }
            if cloud.len() != n {
                return Err(err(
                    Place::File,
                    &format!("{n} points as declared"),
                    &format!("{} rows", cloud.len()),
                ));
            }
        }
        "binary" | "binary_compressed" => {
            let packed = data == "binary";
            let soa;
            let body: &[u8] = if packed {
                &bytes[pos..]
            } else {
                soa = decompress_body(&bytes[pos..], pos, n, stride, path)?;
                &soa
            };
            let need = n.saturating_mul(stride);
            if body.len() < need {
                let at = (pos + body.len() / stride.max(1) * stride) as u64;
                return Err(err(
                    Place::Offset(at),
                    &format!("{n} records of {stride} bytes"),
                    &format!("{} bytes", body.len()),
                ));
            }
            // `binary` packs each point's fields together (record i at i·stride);
            // `binary_compressed` stores field by field (field f of point i at
            // n·offset_f + i·size_f·count_f)
            let at = |f: usize, i: usize| {
                if packed {
                    i * stride + col[f]
                } else {
                    n * col[f] + i * fields[f].size * fields[f].count
                }
            };
            let read = |f: usize, i: usize| read_value(&body[at(f, i)..], &fields[f]);
            for i in 0..n {
                cloud
                    .xyz
                    .push([read(ix, i) as f32, read(iy, i) as f32, read(iz, i) as f32]);
                cloud.intensity.push(ii.map_or(0.0, |f| read(f, i) as f32));
            }
        }
        other => {
            return Err(err(
                Place::Line(header_line),
                "`DATA ascii`, `DATA binary` or `DATA binary_compressed`",
                other,
            ))
        }
    }
    Ok((header, cloud))
}

/// The first value of field `f` at the start of `b` (which holds at least `f.size` bytes).
fn read_value(b: &[u8], f: &Field) -> f64 {
    match (f.ty, f.size) {
        (Ty::F, 4) => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        (Ty::F, _) => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        (Ty::U, 1) => f64::from(b[0]),
        (Ty::I, 1) => f64::from(b[0] as i8),
        (Ty::U, 2) => f64::from(u16::from_le_bytes([b[0], b[1]])),
        (Ty::I, 2) => f64::from(i16::from_le_bytes([b[0], b[1]])),
        (Ty::U, 4) => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        (Ty::I, 4) => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        (Ty::U, _) => u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64,
        (Ty::I, _) => i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64,
    }
}

/// The body of a `binary_compressed` PCD (`pos` is its offset in the file): little-endian
/// u32 compressed size, u32 uncompressed size, then that many LZF bytes, decoding to the
/// `n` points' fields stored field by field (`n · stride` bytes).
fn decompress_body(
    body: &[u8],
    pos: usize,
    n: usize,
    stride: usize,
    path: &Path,
) -> Result<Vec<u8>, SensorError> {
    const F: &str = "pcd binary_compressed";
    let u32_at = |k: usize| {
        body.get(k..k + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| {
                SensorError::malformed(
                    F,
                    path,
                    Place::Offset((pos + k) as u64),
                    "the compressed and uncompressed sizes (2 × u32)",
                    format!("{} bytes", body.len()),
                )
            })
    };
    let (packed, unpacked) = (u32_at(0)?, u32_at(4)?);
    let need = n.saturating_mul(stride);
    if unpacked != need {
        return Err(SensorError::malformed(
            F,
            path,
            Place::Offset((pos + 4) as u64),
            format!("an uncompressed size of {need} bytes ({n} points × {stride})"),
            unpacked.to_string(),
        ));
    }
    let data = body.get(8..8 + packed).ok_or_else(|| {
        SensorError::malformed(
            F,
            path,
            Place::Offset((pos + 8) as u64),
            format!("{packed} bytes of compressed data"),
            format!("{} bytes", body.len().saturating_sub(8)),
        )
    })?;
    super::lzf::decompress(data, need).map_err(|e| {
        let at = match e {
            super::lzf::LzfError::Truncated { at }
            | super::lzf::LzfError::BadReference { at, .. }
            | super::lzf::LzfError::Overflow { at, .. } => pos + 8 + at,
            _ => pos + 8 + packed,
        };
        SensorError::malformed(
            F,
            path,
            Place::Offset(at as u64),
            "valid LZF data",
            e.to_string(),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_bin_round_trip_and_truncation() {
        let c = PointCloud {
            xyz: vec![[1.0, 2.0, 3.0], [-4.5, 0.25, 9.0]],
            intensity: vec![0.5, 0.0],
        };
        let b = to_kitti_bin(&c);
        assert_eq!(parse_kitti_bin(&b, Path::new("x.bin")).unwrap(), c);
        let e = parse_kitti_bin(&b[..30], Path::new("x.bin")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "kitti velodyne `x.bin` at byte 16: expected 16-byte records (4 × float32), found `14 trailing bytes`"
        );
    }

    #[test]
    fn pcd_errors_name_place() {
        let hdr = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n";
        let ok = format!("{hdr}1 2 3\n4 5 6\n");
        let (_, c) = parse_pcd(ok.as_bytes(), Path::new("a.pcd")).unwrap();
        assert_eq!(c.xyz[1], [4.0, 5.0, 6.0]);
        let bad = format!("{hdr}1 2 3\n4 x 6\n");
        let e = parse_pcd(bad.as_bytes(), Path::new("a.pcd")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "pcd `a.pcd`:11: expected a number, found `x`"
        );
        let short = format!("{hdr}1 2 3\n");
        assert!(parse_pcd(short.as_bytes(), Path::new("a.pcd")).is_err());
        let comp = hdr.replace("DATA ascii", "DATA binary_compressed");
        assert!(parse_pcd(comp.as_bytes(), Path::new("a.pcd"))
            .unwrap_err()
            .to_string()
            .contains("compressed and uncompressed sizes"));
        let bin = hdr.replace("DATA ascii", "DATA binary");
        let mut b = bin.into_bytes();
        b.extend_from_slice(&[0u8; 20]);
        let e = parse_pcd(&b, Path::new("b.pcd")).unwrap_err();
        assert!(
            e.to_string().contains("expected 2 records of 12 bytes"),
            "{e}"
        );
        assert!(parse_pcd(b"VERSION .7\nFIELDS x y z\n", Path::new("c.pcd")).is_err());
    }
}
