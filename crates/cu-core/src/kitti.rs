//! KITTI object files: labels and results (`label_2/*.txt`), velodyne scans
//! (`velodyne/*.bin`), split lists (`ImageSets/*.txt`), and an atomic writer.
//!
//! Parsing is strict: a wrong field count, a non-number or a non-finite value is an error
//! naming the file and the 1-based line, as is text that is not UTF-8. CRLF line endings,
//! blank lines and a leading UTF-8 byte order mark are tolerated.

use crate::box3::Box3;
use crate::calib::Rect;
use crate::error::{CoreError, Result};
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The object classes of KITTI's label files.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectType {
    /// `Car`.
    Car,
    /// `Van` (the neighbour class ignored when evaluating Car).
    Van,
    /// `Truck`.
    Truck,
    /// `Pedestrian`.
    Pedestrian,
    /// `Person_sitting` (the neighbour class ignored when evaluating Pedestrian).
    PersonSitting,
    /// `Cyclist`.
    Cyclist,
    /// `Tram`.
    Tram,
    /// `Misc`.
    Misc,
    /// `DontCare`: a region whose objects were not labelled.
    DontCare,
    /// Any other name (a user's own dataset may have more classes); kept as written.
    Other(String),
}

impl ObjectType {
    /// Parses a type name case-insensitively, as the devkit compares class names.
    pub fn parse(name: &str) -> Self {
        match name.to_ascii_lowercase().as_str() {
            "car" => Self::Car,
            "van" => Self::Van,
            "truck" => Self::Truck,
            "pedestrian" => Self::Pedestrian,
            "person_sitting" => Self::PersonSitting,
            "cyclist" => Self::Cyclist,
            "tram" => Self::Tram,
            "misc" => Self::Misc,
            "dontcare" => Self::DontCare,
            _ => Self::Other(name.to_string()),
        }
    }

    /// KITTI's spelling of the name.
    pub fn as_str(&self) -> &str {
        match self {
            Self::Car => "Car",
            Self::Van => "Van",
            Self::Truck => "Truck",
            Self::Pedestrian => "Pedestrian",
            Self::PersonSitting => "Person_sitting",
            Self::Cyclist => "Cyclist",
            Self::Tram => "Tram",
            Self::Misc => "Misc",
            Self::DontCare => "DontCare",
            Self::Other(s) => s,
        }
    }
}

impl fmt::Display for ObjectType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One line of a KITTI label or result file.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Class.
    pub kind: ObjectType,
    /// Truncation in [0, 1] (share of the object outside the image); -1 for DontCare.
    pub truncated: f64,
    /// Occlusion level: 0 fully visible, 1 partly, 2 largely occluded, 3 unknown; -1 for
    /// DontCare.
    pub occluded: i32,
    /// Observation angle, radians, in [-pi, pi].
    pub alpha: f64,
    /// 2D box in image 2, px.
    pub bbox: Rect,
    /// 3D box in the camera rect frame (see [`Box3`]).
    pub box3: Box3,
    /// Detection score (result files only, the 16th field).
    pub score: Option<f64>,
}

/// At most 40 characters of `s`, for an error message (a field may be megabytes long).
pub(crate) fn shorten(s: &str) -> String {
    const MAX: usize = 40;
    match s.char_indices().nth(MAX) {
        None => s.to_string(),
        Some((i, _)) => format!("{}... ({} bytes)", &s[..i], s.len()),
    }
}

/// `text` without a leading UTF-8 byte order mark (as some Windows editors write).
pub(crate) fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

/// Reads a text file: an error naming the file if it cannot be read, and the file and line
/// of the first byte that is not UTF-8.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io("read", path, e))?;
    decode_text(path, bytes)
}

/// The bytes read from `path` as text: an error naming the file and the line of the first
/// byte that is not UTF-8 (for readers that handle the reading, e.g. a missing file, apart).
pub fn decode_text(path: &Path, bytes: Vec<u8>) -> Result<String> {
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = 1 + e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count();
        parse_err(path, line, format!("not UTF-8 text (byte {at})"))
    })
}

fn parse_err(path: &Path, line: usize, msg: impl Into<String>) -> CoreError {
    CoreError::Parse {
        path: path.into(),
        line,
        msg: msg.into(),
    }
}

impl Object {
    /// Parses one line (15 fields, or 16 with a score). `path` and `line` name it in errors.
    pub fn parse_line(text: &str, path: &Path, line: usize) -> Result<Self> {
        let f: Vec<&str> = text.split_whitespace().collect();
        if f.len() != 15 && f.len() != 16 {
            return Err(parse_err(
                path,
                line,
                format!("expected 15 or 16 fields, found {}", f.len()),
            ));
        }
        let mut v = [0.0f64; 15];
        for (i, s) in f.iter().enumerate().skip(1) {
            let x: f64 = s.parse().map_err(|_| {
                parse_err(
                    path,
                    line,
                    format!("field {} is not a number: {:?}", i + 1, shorten(s)),
                )
            })?;
            if !x.is_finite() {
                return Err(parse_err(
                    path,
                    line,
                    format!("field {} is not finite: {:?}", i + 1, shorten(s)),
                ));
            }
            if i < 15 {
                v[i] = x;
            }
        }
        let occ = v[2];
        if occ.fract() != 0.0 {
            return Err(parse_err(
                path,
                line,
                format!("occlusion must be an integer, found {}", f[2]),
            ));
        }
        let score = if f.len() == 16 {
            let s: f64 = f[15]
                .parse()
                .map_err(|_| parse_err(path, line, "score is not a number"))?;
            if !s.is_finite() {
                return Err(parse_err(path, line, "score is not finite"));
            }
            Some(s)
        } else {
            None
        };
        Ok(Self {
            kind: ObjectType::parse(f[0]),
            truncated: v[1],
            occluded: occ as i32,
            alpha: v[3],
            bbox: Rect {
                x1: v[4],
                y1: v[5],
                x2: v[6],
                y2: v[7],
            },
            box3: Box3::from_kitti(v[8], v[9], v[10], v[11], v[12], v[13], v[14]),
            score,
        })
    }

    /// Formats the object as a KITTI line (no newline): 2 decimals as KITTI's own labels,
    /// and the score, when there is one, with 4.
    pub fn to_line(&self) -> String {
        let b = &self.box3;
        let mut s = format!(
            "{} {:.2} {} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2}",
            self.kind,
            self.truncated,
            self.occluded,
            self.alpha,
            self.bbox.x1,
            self.bbox.y1,
            self.bbox.x2,
            self.bbox.y2,
            b.h,
            b.w,
            b.l,
            b.x,
            b.y,
            b.z,
            b.ry
        );
        if let Some(score) = self.score {
            s.push_str(&format!(" {score:.4}"));
        }
        s
    }
}

/// Parses the text of a label or result file; `path` names the file in errors.
///
/// ```
/// use cu_core::CoreError;
/// use cu_core::kitti::{ObjectType, format_objects, parse_objects};
/// use std::path::Path;
///
/// let text = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n\
///             Pedestrian 0.00 0 0.21 423.17 173.67 433.17 224.03 1.60 0.48 0.77 -5.12 1.85 36.60 0.07 0.93\n";
/// let objects = parse_objects(text, Path::new("label_2/000001.txt"))?;
/// assert_eq!(objects.len(), 2);
/// assert_eq!(objects[0].kind, ObjectType::Car);
/// assert_eq!(objects[0].box3.z, 46.70);
/// assert_eq!(objects[0].score, None);
/// assert_eq!(objects[1].score, Some(0.93)); // a result line's 16th field
/// // Written back with KITTI's precision, the lines read the same.
/// assert_eq!(parse_objects(&format_objects(&objects), Path::new("x.txt"))?, objects);
/// // A wrong field count names the file and the line.
/// let e = parse_objects("Car 0 0\n", Path::new("label_2/000002.txt"));
/// assert!(matches!(&e, Err(CoreError::Parse { line: 1, .. })));
/// assert!(e.unwrap_err().to_string().ends_with("label_2/000002.txt:1"));
/// # Ok::<(), CoreError>(())
/// ```
pub fn parse_objects(text: &str, path: &Path) -> Result<Vec<Object>> {
    Ok(parse_objects_with_lines(text, path)?
        .into_iter()
        .map(|(_, o)| o)
        .collect())
}

/// [`parse_objects`], each object with its 1-based line number.
pub fn parse_objects_with_lines(text: &str, path: &Path) -> Result<Vec<(usize, Object)>> {
    strip_bom(text)
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| Object::parse_line(l, path, i + 1).map(|o| (i + 1, o)))
        .collect()
}

/// Reads a label or result file.
pub fn read_objects(path: &Path) -> Result<Vec<Object>> {
    let text = read_text(path)?;
    parse_objects(&text, path)
}

/// [`read_objects`], each object with its 1-based line number.
pub fn read_objects_with_lines(path: &Path) -> Result<Vec<(usize, Object)>> {
    let text = read_text(path)?;
    parse_objects_with_lines(&text, path)
}

/// The largest height, width or length of a box that makes sense, metres. KITTI's largest
/// objects (trams, trucks) are under 40 m long; anything above this is a broken label.
pub const MAX_BOX_SIZE_M: f64 = 100.0;

/// Why an object's 3D size makes no sense, or `None`: a height, width or length that is zero,
/// negative, not finite, or above [`MAX_BOX_SIZE_M`]. `DontCare` regions (sizes `-1` by
/// KITTI's convention) are never flagged. The parsers accept such boxes (the official devkit
/// does too); `cu check` reports them as errors and `cu eval` warns.
pub fn implausible_size(o: &Object) -> Option<String> {
    if o.kind == ObjectType::DontCare {
        return None;
    }
    let b = &o.box3;
    let bad: Vec<String> = [("h", b.h), ("w", b.w), ("l", b.l)]
        .into_iter()
        .filter(|&(_, v)| !(v > 0.0 && v <= MAX_BOX_SIZE_M))
        .map(|(n, v)| {
            if v.abs() >= 1e6 {
                format!("{n} = {v:e}")
            } else {
                format!("{n} = {v}")
            }
        })
        .collect();
    (!bad.is_empty()).then(|| {
        format!(
            "{} box with an implausible size ({}; sizes must be in (0, {MAX_BOX_SIZE_M}] m)",
            o.kind,
            bad.join(", ")
        )
    })
}

/// The objects of a file whose size makes no sense ([`implausible_size`]), as parse errors
/// naming `path` and the line.
pub fn size_errors(path: &Path, objects: &[(usize, Object)]) -> Vec<CoreError> {
    objects
        .iter()
        .filter_map(|(line, o)| implausible_size(o).map(|msg| parse_err(path, *line, msg)))
        .collect()
}

/// Formats objects as the text of a label or result file (one line each, `\n` endings).
pub fn format_objects(objects: &[Object]) -> String {
    let mut s = String::new();
    for o in objects {
        s.push_str(&o.to_line());
        s.push('\n');
    }
    s
}

/// One velodyne return: x forward, y left, z up (metres), reflectance in [0, 1].
pub type VeloPoint = [f32; 4];

/// Decodes a velodyne scan (little-endian float32 x y z reflectance, 16 bytes a point).
/// Fails if the size is not a multiple of 16 or a value is not finite.
pub fn parse_velodyne(bytes: &[u8], path: &Path) -> Result<Vec<VeloPoint>> {
    if !bytes.len().is_multiple_of(16) {
        return Err(CoreError::Format {
            path: path.into(),
            msg: format!(
                "velodyne scan size {} is not a multiple of 16 bytes (float32 x y z r)",
                bytes.len()
            ),
        });
    }
    let mut out = Vec::with_capacity(bytes.len() / 16);
    for (i, chunk) in bytes.chunks_exact(16).enumerate() {
        let mut p = [0.0f32; 4];
        for (k, b) in chunk.chunks_exact(4).enumerate() {
            p[k] = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        if p.iter().any(|v| !v.is_finite()) {
            return Err(CoreError::Format {
                path: path.into(),
                msg: format!("point {i} has a non-finite value {p:?}"),
            });
        }
        out.push(p);
    }
    Ok(out)
}

/// Reads a velodyne scan (see [`parse_velodyne`]).
pub fn read_velodyne(path: &Path) -> Result<Vec<VeloPoint>> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io("read", path, e))?;
    parse_velodyne(&bytes, path)
}

/// Encodes a velodyne scan as KITTI's .bin bytes.
pub fn encode_velodyne(points: &[VeloPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// The longest frame id, bytes: `<id>.txt` must fit a file name (255 bytes on Linux).
pub const MAX_ID_BYTES: usize = 200;

/// Parses a split list (one frame id a line, e.g. `000123`). Ids must be non-empty, free
/// of whitespace, control characters and path separators, not `.` or `..` (an id names files
/// under the dataset root, never outside it), at most [`MAX_ID_BYTES`] long, and unique.
pub fn parse_split(text: &str, path: &Path) -> Result<Vec<String>> {
    let mut ids = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (i, raw) in strip_bom(text).lines().enumerate() {
        let id = raw.trim();
        if id.is_empty() {
            continue;
        }
        if id.contains(|c: char| c.is_whitespace() || c.is_control() || c == '/' || c == '\\')
            || id == ".."
            || id == "."
            || id.len() > MAX_ID_BYTES
        {
            return Err(parse_err(
                path,
                i + 1,
                format!("not a frame id: {:?}", shorten(id)),
            ));
        }
        if !seen.insert(id.to_string()) {
            return Err(parse_err(
                path,
                i + 1,
                format!("duplicate frame id {}", shorten(id)),
            ));
        }
        ids.push(id.to_string());
    }
    Ok(ids)
}

/// Reads a split list (see [`parse_split`]).
pub fn read_split(path: &Path) -> Result<Vec<String>> {
    let text = read_text(path)?;
    parse_split(&text, path)
}

/// The temporary name [`write_atomic`] writes `name` under: `.<name>.tmp.<pid>.<thread>.<n>`,
/// unique per writer (process id, thread id and a process-wide counter), so that two threads
/// or processes writing the same path never share a temporary file.
fn temp_name(name: &str) -> String {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    // `ThreadId` prints as `ThreadId(7)`: keep the digits.
    let thread: String = format!("{:?}", std::thread::current().id())
        .chars()
        .filter(char::is_ascii_digit)
        .collect();
    format!(".{name}.tmp.{}.{thread}.{n}", std::process::id())
}

/// Writes `bytes` to `path` atomically: into a temporary file in the same directory (a name
/// unique to this call), then renamed over `path`, so that a reader never sees a half-written
/// file and an existing file is replaced whole or not at all. Concurrent writers of one path
/// each replace it whole; the last rename wins.
///
/// # Errors
/// [`CoreError::NotAFile`] for a path without a file name, [`CoreError::Io`] if the file
/// cannot be written or renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| CoreError::NotAFile { path: path.into() })?;
    let tmp = dir.join(temp_name(&name.to_string_lossy()));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_data()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        CoreError::io("write", path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LABEL: &str = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\r\n\
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\r\n\r\n";

    #[test]
    fn parses_label_lines_with_crlf() {
        let objs = parse_objects(LABEL, Path::new("l.txt")).unwrap();
        assert_eq!(objs.len(), 2);
        assert_eq!(objs[0].kind, ObjectType::Car);
        assert_eq!(objs[0].box3.l, 3.69);
        assert_eq!(objs[0].box3.z, 58.49);
        assert_eq!(objs[1].kind, ObjectType::DontCare);
        assert_eq!(objs[1].occluded, -1);
        assert_eq!(objs[0].score, None);
        let again = parse_objects(&format_objects(&objs), Path::new("l.txt")).unwrap();
        assert_eq!(again, objs);
    }

    #[test]
    fn implausible_sizes_are_named_with_their_line() {
        let text = "Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 2 30 0.1\n\n\
Car 0 0 0 1 2 3 4 0 1.6 3.9 1 2 30 0.1\n\
Van 0 0 0 1 2 3 4 1.5 -1.6 1e308 1 2 30 0.1\n\
Truck 0 0 0 1 2 3 4 1.5 1.6 100.5 1 2 30 0.1\n\
Tram 0 0 0 1 2 3 4 3.5 2.6 100 1 2 30 0.1\n\
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n";
        let p = Path::new("label_2/000007.txt");
        let objs = parse_objects_with_lines(text, p).unwrap();
        assert_eq!(
            objs.iter().map(|(l, _)| *l).collect::<Vec<_>>(),
            [1, 3, 4, 5, 6, 7]
        );
        let found = size_errors(p, &objs);
        let lines: Vec<usize> = found
            .iter()
            .filter_map(|e| match e {
                CoreError::Parse { line, .. } => Some(*line),
                _ => None,
            })
            .collect();
        assert_eq!(lines, [3, 4, 5]);
        let errs: Vec<String> = found.iter().map(|e| e.to_string()).collect();
        assert_eq!(errs.len(), 3, "{errs:?}");
        assert!(
            errs[0].contains("h = 0") && errs[0].ends_with("label_2/000007.txt:3"),
            "{}",
            errs[0]
        );
        assert!(
            errs[1].contains("w = -1.6")
                && errs[1].contains("l = 1e308")
                && errs[1].ends_with(":4"),
            "{}",
            errs[1]
        );
        assert!(errs[2].contains("l = 100.5") && errs[2].ends_with(":5"));
        let mut nan = objs[0].1.clone();
        nan.box3.h = f64::NAN;
        assert!(implausible_size(&nan).is_some());
    }

    #[test]
    fn bom_tolerated_long_fields_shortened_non_utf8_located() {
        let bom = format!("\u{feff}{LABEL}");
        let objs = parse_objects(&bom, Path::new("l.txt")).unwrap();
        assert_eq!(objs[0].kind, ObjectType::Car);
        assert_eq!(
            parse_split("\u{feff}000001\n", Path::new("s.txt")).unwrap(),
            ["000001"]
        );
        let long = format!(
            "Car 0 0 0 1 2 3 4 1 1 1 1 1 {} 1",
            "9".repeat(1_000_000) + "x"
        );
        let msg = parse_objects(&long, Path::new("l.txt"))
            .unwrap_err()
            .to_string();
        assert!(msg.len() < 200 && msg.ends_with("l.txt:1"), "{}", msg.len());
        assert!(parse_split(&"7".repeat(100_000).replace('7', "../"), Path::new("s.txt")).is_err());
        for bad in [".", "..", "a\u{0}b", "a\u{7}"] {
            assert!(parse_split(bad, Path::new("s.txt")).is_err(), "{bad:?}");
        }
        let dir = std::env::temp_dir().join(format!("cu-core-utf8-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bin.txt");
        std::fs::write(&p, b"000001\n000002\n\xff\xfe\n").unwrap();
        let msg = read_split(&p).unwrap_err().to_string();
        assert!(
            msg.contains("not UTF-8") && msg.ends_with("bin.txt:3"),
            "{msg}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn case_insensitive_types() {
        assert_eq!(ObjectType::parse("car"), ObjectType::Car);
        assert_eq!(
            ObjectType::parse("PERSON_SITTING"),
            ObjectType::PersonSitting
        );
        assert_eq!(ObjectType::parse("Bus"), ObjectType::Other("Bus".into()));
    }

    #[test]
    fn errors_name_file_and_line() {
        let bad = "Car 0 0 0 1 2 3 4 1 1 1 1 1 1\n";
        let e = parse_objects(&format!("{}{bad}", LABEL), Path::new("label_2/000001.txt"));
        assert!(
            matches!(&e, Err(CoreError::Parse { path, line: 4, .. }) if path.ends_with("label_2/000001.txt")),
            "{e:?}"
        );
        let msg = e.unwrap_err().to_string();
        assert!(
            msg.contains("found 14") && msg.ends_with("label_2/000001.txt:4"),
            "{msg}"
        );
        let nan = LABEL.replace("58.49", "NaN");
        let msg = parse_objects(&nan, Path::new("a.txt"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("not finite") && msg.ends_with("a.txt:1"),
            "{msg}"
        );
        let occ = LABEL.replace("Car 0.00 0", "Car 0.00 0.5");
        assert!(parse_objects(&occ, Path::new("a.txt")).is_err());
    }

    #[test]
    fn result_lines_carry_a_score() {
        let line = "Car -1 -1 -1.5 10 20 30 40 1.5 1.6 3.9 1 2 30 0.1 0.8765";
        let o = Object::parse_line(line, Path::new("r.txt"), 1).unwrap();
        assert_eq!(o.score, Some(0.8765));
        assert!(o.to_line().ends_with(" 0.8765"));
    }

    #[test]
    fn velodyne_roundtrip_and_errors() {
        let pts = vec![[1.0f32, 2.0, 3.0, 0.5], [-4.0, 5.0, -6.0, 0.0]];
        let bytes = encode_velodyne(&pts);
        assert_eq!(parse_velodyne(&bytes, Path::new("v.bin")).unwrap(), pts);
        let msg = parse_velodyne(&bytes[..20], Path::new("v.bin"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("multiple of 16") && msg.ends_with("v.bin"),
            "{msg}"
        );
        let mut nan = pts.clone();
        nan[1][2] = f32::NAN;
        assert!(parse_velodyne(&encode_velodyne(&nan), Path::new("v.bin")).is_err());
    }

    #[test]
    fn split_lists() {
        let ids = parse_split("000001\r\n000002\n\n", Path::new("val.txt")).unwrap();
        assert_eq!(ids, ["000001", "000002"]);
        assert!(parse_split("000001\n000001\n", Path::new("val.txt")).is_err());
        assert!(parse_split("../etc\n", Path::new("val.txt")).is_err());
    }

    #[test]
    fn atomic_write_replaces_whole() {
        let dir = std::env::temp_dir().join(format!("cu-core-aw-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
        for bad in ["/", "..", "a/.."] {
            let e = write_atomic(Path::new(bad), b"x");
            assert!(
                matches!(&e, Err(CoreError::NotAFile { path }) if path == Path::new(bad)),
                "{e:?}"
            );
        }
    }

    #[test]
    fn temp_names_differ_per_call_and_thread() {
        let a = temp_name("x.txt");
        let b = temp_name("x.txt");
        assert_ne!(a, b);
        let c = std::thread::spawn(|| temp_name("x.txt")).join().unwrap();
        assert_ne!(a, c);
        assert!(a.starts_with(".x.txt.tmp."), "{a}");
    }

    /// Many threads writing one path at once: with a temporary name per process (as before),
    /// two writers shared one temporary file, so one's rename failed or moved the other's
    /// half-written bytes into place. Now every write succeeds, the file is always one whole
    /// payload, and no temporary file is left.
    #[test]
    fn concurrent_writers_of_one_path_never_collide() {
        let dir = std::env::temp_dir().join(format!("cu-core-awc-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("same.txt");
        // Payloads of different lengths and bytes: a mix of two shows as a wrong length or
        // a wrong byte.
        let payload = |t: usize, i: usize| vec![b'a' + (t % 26) as u8; 1000 + 97 * t + i % 7];
        let threads = 16;
        let rounds = 50;
        std::thread::scope(|s| {
            for t in 0..threads {
                let (p, payload) = (&p, &payload);
                s.spawn(move || {
                    for i in 0..rounds {
                        write_atomic(p, &payload(t, i)).unwrap();
                        let got = std::fs::read(p).unwrap();
                        let ok = (0..threads).any(|u| (0..7).any(|k| got == payload(u, k)));
                        assert!(ok, "a torn file of {} bytes", got.len());
                    }
                });
            }
        });
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["same.txt"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
