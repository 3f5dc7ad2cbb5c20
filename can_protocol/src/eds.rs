//! A CiA 306 device description reader (EDS, and DCF: an EDS with the configured values), and
//! the checks of a CiA 402 drive against one.
//!
//! The INI dialect of CiA 306 is read by hand (about 200 lines) rather than with an INI crate:
//! section and key names are case-insensitive, `;` starts a comment line, CRLF and LF both end a
//! line, and a key given twice in one section (or a section given twice) is an error, and every
//! error names the file, the line, the section and the key. `rust-ini` (case-insensitive only
//! behind a feature, duplicate keys silently kept as multi-values, no line numbers) and
//! `configparser` (duplicates overwrite, no line numbers) would each need the same amount of
//! code around them to produce those errors.
//!
//! What is read:
//! - `[FileInfo]` (kept as written), `[DeviceInfo]`: `VendorName`, `VendorNumber`,
//!   `ProductName`, `ProductNumber`, `RevisionNumber`, `BaudRate_<kbit/s>`;
//! - the object lists `[MandatoryObjects]`, `[OptionalObjects]`, `[ManufacturerObjects]`
//!   (`SupportedObjects=n`, `1=0x1000` …; a listed object without its section is an error);
//! - object sections `[1018]` and sub-object sections `[1018sub1]` (subindex in hex), with
//!   `ObjectType` (0x7 VAR, default; 0x8 ARRAY; 0x9 RECORD; 0x2 DOMAIN), `DataType` (the CiA 301
//!   codes 0x0001..=0x001B), `AccessType` (`ro`, `wo`, `rw`, `rwr`, `rww`, `const`),
//!   `DefaultValue` and, in a DCF, `ParameterValue` (decimal, `0x` hex, a leading `0` octal,
//!   `$NODEID+…` / `…+$NODEID`), `PDOMapping` (0/1), `LowLimit`, `HighLimit`, and
//!   `CompactSubObj=n` (sub-objects 1..=n of the object's type, CiA 306 §4.5.2);
//! - in a DCF, `[DeviceComissioning]` (CiA 306's spelling) `NodeID` and `Baudrate`.
//!
//! Other sections (`[Comments]`, `[DummyUsage]`, `[Tools]`, vendor sections) are skipped. A
//! file that is not UTF-8 (vendor files often are Windows-1252) is read with the invalid bytes
//! replaced; only names and descriptions can contain them.

use crate::od;
use crate::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// Largest description file read, bytes (real drive EDS files are 50–500 KB).
pub const MAX_EDS_BYTES: u64 = 8 << 20;

/// A CiA 301 data type code of a description (`DataType=0x0007`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EdsType(u16);

impl EdsType {
    /// UNSIGNED8.
    pub const U8: EdsType = EdsType(0x0005);
    /// UNSIGNED16.
    pub const U16: EdsType = EdsType(0x0006);
    /// UNSIGNED32.
    pub const U32: EdsType = EdsType(0x0007);
    /// INTEGER8.
    pub const I8: EdsType = EdsType(0x0002);
    /// INTEGER16.
    pub const I16: EdsType = EdsType(0x0003);
    /// INTEGER32.
    pub const I32: EdsType = EdsType(0x0004);

    /// The type of code `c`, if CiA 301 defines it (0x0001..=0x001B without the reserved 0x000E
    /// and 0x0017).
    pub fn new(c: u16) -> Option<Self> {
        (Self(c).name() != "reserved").then_some(Self(c))
    }

    /// The CiA 301 code.
    pub const fn code(self) -> u16 {
        self.0
    }

    /// The CiA 301 name.
    pub const fn name(self) -> &'static str {
        match self.0 {
            0x01 => "BOOLEAN",
            0x02 => "INTEGER8",
            0x03 => "INTEGER16",
            0x04 => "INTEGER32",
            0x05 => "UNSIGNED8",
            0x06 => "UNSIGNED16",
            0x07 => "UNSIGNED32",
            0x08 => "REAL32",
            0x09 => "VISIBLE_STRING",
            0x0A => "OCTET_STRING",
            0x0B => "UNICODE_STRING",
            0x0C => "TIME_OF_DAY",
            0x0D => "TIME_DIFFERENCE",
            0x0F => "DOMAIN",
            0x10 => "INTEGER24",
            0x11 => "REAL64",
            0x12 => "INTEGER40",
            0x13 => "INTEGER48",
            0x14 => "INTEGER56",
            0x15 => "INTEGER64",
            0x16 => "UNSIGNED24",
            0x18 => "UNSIGNED40",
            0x19 => "UNSIGNED48",
            0x1A => "UNSIGNED56",
            0x1B => "UNSIGNED64",
            _ => "reserved",
        }
    }

    /// (signed, bits) of an integer type (BOOLEAN is an unsigned 1-bit integer here).
    pub const fn integer(self) -> Option<(bool, u32)> {
        Some(match self.0 {
            0x01 => (false, 1),
            0x02 => (true, 8),
            0x03 => (true, 16),
            0x04 => (true, 32),
            0x05 => (false, 8),
            0x06 => (false, 16),
            0x07 => (false, 32),
            0x10 => (true, 24),
            0x12 => (true, 40),
            0x13 => (true, 48),
            0x14 => (true, 56),
            0x15 => (true, 64),
            0x16 => (false, 24),
            0x18 => (false, 40),
            0x19 => (false, 48),
            0x1A => (false, 56),
            0x1B => (false, 64),
            _ => return None,
        })
    }

    /// The object dictionary type of the same name, where this crate has one.
    pub const fn od_type(self) -> Option<od::DataType> {
        Some(match self.0 {
            0x01 => od::DataType::Boolean,
            0x02 => od::DataType::I8,
            0x03 => od::DataType::I16,
            0x04 => od::DataType::I32,
            0x05 => od::DataType::U8,
            0x06 => od::DataType::U16,
            0x07 => od::DataType::U32,
            0x08 => od::DataType::F32,
            0x09 => od::DataType::VisibleString,
            0x0F => od::DataType::Domain,
            0x1B => od::DataType::U64,
            _ => return None,
        })
    }

    /// The inclusive range of an integer type.
    fn bounds(self) -> Option<(i128, i128)> {
        let (signed, bits) = self.integer()?;
        Some(if signed {
            (-(1i128 << (bits - 1)), (1i128 << (bits - 1)) - 1)
        } else {
            (0, (1i128 << bits) - 1)
        })
    }
}

/// `AccessType` of a (sub-)object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AccessType {
    /// `ro`: read only (the value may change, e.g. a statusword).
    Ro,
    /// `wo`: write only.
    Wo,
    /// `rw`: read and write.
    Rw,
    /// `rwr`: read and write, mapped into TPDOs ("read" by the network).
    Rwr,
    /// `rww`: read and write, mapped into RPDOs ("written" by the network).
    Rww,
    /// `const`: a constant.
    Const,
}

impl AccessType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "ro" => Self::Ro,
            "wo" => Self::Wo,
            "rw" => Self::Rw,
            "rwr" => Self::Rwr,
            "rww" => Self::Rww,
            "const" => Self::Const,
            _ => return None,
        })
    }

    /// The spelling in a description.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Ro => "ro",
            Self::Wo => "wo",
            Self::Rw => "rw",
            Self::Rwr => "rwr",
            Self::Rww => "rww",
            Self::Const => "const",
        }
    }

    /// Readable over SDO.
    pub const fn readable(self) -> bool {
        !matches!(self, Self::Wo)
    }

    /// Writable over SDO.
    pub const fn writable(self) -> bool {
        matches!(self, Self::Wo | Self::Rw | Self::Rwr | Self::Rww)
    }

    /// The object dictionary access of the same meaning.
    pub const fn od_access(self) -> od::Access {
        match self {
            Self::Ro => od::Access::Ro,
            Self::Wo => od::Access::Wo,
            Self::Rw | Self::Rwr | Self::Rww => od::Access::Rw,
            Self::Const => od::Access::Const,
        }
    }
}

/// `ObjectType` of an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectType {
    /// 0x2 DOMAIN.
    Domain,
    /// 0x7 VAR (the default): the value is sub-object 0.
    Var,
    /// 0x8 ARRAY.
    Array,
    /// 0x9 RECORD.
    Record,
}

/// A value of a description: an integer (possibly relative to the node id), a real, or text.
#[derive(Debug, Clone, PartialEq)]
pub enum EdsValue {
    /// An integer; with `plus_node_id` the node id is added (`$NODEID+0x180`).
    Int {
        /// The integer (the offset, for a node-relative value).
        value: i128,
        /// Whether the node id is added.
        plus_node_id: bool,
    },
    /// REAL32 / REAL64.
    Real(f64),
    /// A string, octet string or domain, as written.
    Text(String),
}

impl EdsValue {
    /// The integer for a device on `node` (`None` for a real or text).
    pub fn int_for(&self, node: u8) -> Option<i128> {
        match *self {
            EdsValue::Int {
                value,
                plus_node_id,
            } => Some(if plus_node_id {
                value.saturating_add(i128::from(node))
            } else {
                value
            }),
            _ => None,
        }
    }

    /// The integer, if it does not depend on the node id.
    pub fn int(&self) -> Option<i128> {
        match *self {
            EdsValue::Int {
                value,
                plus_node_id: false,
            } => Some(value),
            _ => None,
        }
    }
}

/// A sub-object (or the value of a VAR, as sub-object 0).
#[derive(Debug, Clone, PartialEq)]
pub struct SubObject {
    /// `ParameterName`.
    pub name: String,
    /// `DataType`.
    pub data_type: EdsType,
    /// `AccessType`.
    pub access: AccessType,
    /// `DefaultValue` (`None`: not given or empty).
    pub default: Option<EdsValue>,
    /// `ParameterValue` of a DCF.
    pub parameter_value: Option<EdsValue>,
    /// `PDOMapping=1`.
    pub pdo_mapping: bool,
    /// `LowLimit`.
    pub low_limit: Option<EdsValue>,
    /// `HighLimit`.
    pub high_limit: Option<EdsValue>,
    /// Line of the sub-object's section (or of the object's, for a VAR or a compact entry).
    pub line: usize,
}

/// An object.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// `ParameterName`.
    pub name: String,
    /// `ObjectType`.
    pub object_type: ObjectType,
    /// The sub-objects by subindex (a VAR has sub-object 0 only).
    pub subs: BTreeMap<u8, SubObject>,
    /// Line of the object's section.
    pub line: usize,
}

/// `[DeviceInfo]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeviceInfo {
    /// `VendorName`.
    pub vendor_name: String,
    /// `VendorNumber` (0x1018:1).
    pub vendor_number: Option<u32>,
    /// `ProductName`.
    pub product_name: String,
    /// `ProductNumber` (0x1018:2).
    pub product_number: Option<u32>,
    /// `RevisionNumber` (0x1018:3).
    pub revision_number: Option<u32>,
    /// The bit rates marked supported (`BaudRate_1000=1`), kbit/s, ascending.
    pub baud_rates_kbit: Vec<u32>,
}

/// `[DeviceComissioning]` of a DCF.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Commissioning {
    /// `NodeID`.
    pub node_id: Option<u8>,
    /// `Baudrate`, kbit/s.
    pub baudrate_kbit: Option<u32>,
}

/// A parsed EDS or DCF.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceDescription {
    /// The file it was read from (for messages).
    pub file: String,
    /// `[FileInfo]`, keys lower-cased.
    pub file_info: BTreeMap<String, String>,
    /// `[DeviceInfo]`.
    pub device_info: DeviceInfo,
    /// The objects by index.
    pub objects: BTreeMap<u16, Object>,
    /// `[DeviceComissioning]`, in a DCF.
    pub commissioning: Option<Commissioning>,
}

/// One `[section]` of the file: its name as written, its line, its keys (lower-cased) with the
/// value and line.
struct Section<'a> {
    name: &'a str,
    line: usize,
    keys: BTreeMap<String, (&'a str, usize, &'a str)>,
}

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, line: usize, section: &str, key: &str, reason: impl Into<String>) -> Error {
        Error::Eds {
            file: self.file.to_owned(),
            line,
            section: section.to_owned(),
            key: key.to_owned(),
            reason: reason.into(),
        }
    }
}

impl<'a> Section<'a> {
    /// (value, line) of `key` (lower-case).
    fn get(&self, key: &str) -> Option<(&'a str, usize)> {
        self.keys.get(key).map(|&(v, l, _)| (v, l))
    }
}

/// Splits the text into sections; a duplicate section or key is an error.
fn sections<'a>(ctx: &Ctx<'_>, text: &'a str) -> Result<Vec<Section<'a>>> {
    let mut out: Vec<Section<'a>> = Vec::new();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for (n, raw) in text.split('\n').enumerate() {
        let line = n + 1;
        let l = raw.trim_end_matches('\r').trim();
        if l.is_empty() || l.starts_with(';') {
            continue;
        }
        if let Some(rest) = l.strip_prefix('[') {
            let Some(name) = rest.strip_suffix(']') else {
                return Err(ctx.err(line, l, "", "a section header must end with ']'"));
            };
            let name = name.trim();
            if name.is_empty() {
                return Err(ctx.err(line, "", "", "empty section name"));
            }
            if let Some(first) = seen.insert(name.to_ascii_lowercase(), line) {
                return Err(ctx.err(
                    line,
                    name,
                    "",
                    format!("section given twice (first on line {first})"),
                ));
            }
            out.push(Section {
                name,
                line,
                keys: BTreeMap::new(),
            });
            continue;
        }
        let Some(sec) = out.last_mut() else {
            return Err(ctx.err(line, "", l, "a key before the first [section]"));
        };
        let Some((k, v)) = l.split_once('=') else {
            return Err(ctx.err(line, sec.name, l, "not a key=value line"));
        };
        let k = k.trim();
        if k.is_empty() {
            return Err(ctx.err(line, sec.name, "", "empty key"));
        }
        if let Some(&(_, first, _)) = sec.keys.get(&k.to_ascii_lowercase()) {
            return Err(ctx.err(
                line,
                sec.name,
                k,
                format!("key given twice in the section (first on line {first})"),
            ));
        }
        sec.keys.insert(k.to_ascii_lowercase(), (v.trim(), line, k));
    }
    Ok(out)
}

/// An unsigned integer of CiA 306: decimal, `0x` hex, or octal with a leading `0`.
fn parse_unsigned(s: &str) -> Option<u128> {
    let s = s.trim();
    if let Some(h) = s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        if h.is_empty() || !h.bytes().all(|b| b.is_ascii_hexdigit()) {
            return None;
        }
        return u128::from_str_radix(h, 16).ok();
    }
    if s.len() > 1 && s.starts_with('0') {
        if !s.bytes().all(|b| (b'0'..=b'7').contains(&b)) {
            return None;
        }
        return u128::from_str_radix(&s[1..], 8).ok();
    }
    if !s.bytes().all(|b| b.is_ascii_digit()) || s.is_empty() {
        return None;
    }
    s.parse().ok()
}

/// An integer (optionally negative) of CiA 306.
fn parse_integer(s: &str) -> Option<i128> {
    let s = s.trim();
    let (neg, body) = match s.strip_prefix('-') {
        Some(b) => (true, b),
        None => (false, s.strip_prefix('+').unwrap_or(s)),
    };
    let v = i128::try_from(parse_unsigned(body)?).ok()?;
    Some(if neg { -v } else { v })
}

/// A value of `ty` as written (`None`: empty). `$NODEID` terms are allowed where
/// `node_relative` (DefaultValue, ParameterValue).
fn parse_value(
    s: &str,
    ty: EdsType,
    node_relative: bool,
) -> std::result::Result<Option<EdsValue>, String> {
    let s = s.trim();
    if s.is_empty() {
        return Ok(None);
    }
    if let Some((lo, hi)) = ty.bounds() {
        let lower = s.to_ascii_lowercase();
        let (plus_node_id, expr) = if let Some(i) = lower.find("$nodeid") {
            if !node_relative {
                return Err(format!("{s:?}: $NODEID is not allowed here"));
            }
            let (a, b) = (&s[..i], &s[i + "$nodeid".len()..]);
            let a = a.trim().trim_end_matches('+').trim();
            let b = b.trim().trim_start_matches('+').trim();
            match (a.is_empty(), b.is_empty()) {
                (true, true) => (true, "0"),
                (true, false) => (true, b),
                (false, true) => (true, a),
                (false, false) => {
                    return Err(format!("{s:?}: one term besides $NODEID at most"));
                }
            }
        } else {
            (false, s)
        };
        let v = parse_integer(expr).ok_or_else(|| {
            format!(
                "{s:?} is not an integer (decimal, 0x hex, 0 octal{})",
                if node_relative { ", $NODEID+n" } else { "" }
            )
        })?;
        // A node-relative value is checked with the node ids 1..=127 added.
        let (vlo, vhi) = if plus_node_id {
            (v.saturating_add(1), v.saturating_add(127))
        } else {
            (v, v)
        };
        if vlo < lo || vhi > hi {
            return Err(format!(
                "{s:?} is outside the range of {} ({lo}..={hi})",
                ty.name()
            ));
        }
        return Ok(Some(EdsValue::Int {
            value: v,
            plus_node_id,
        }));
    }
    if matches!(ty.code(), 0x08 | 0x11) {
        return s
            .parse::<f64>()
            .map(|v| Some(EdsValue::Real(v)))
            .map_err(|_| format!("{s:?} is not a number"));
    }
    Ok(Some(EdsValue::Text(s.to_owned())))
}

/// The object-type independent keys of a VAR or sub-object section.
fn sub_object(
    ctx: &Ctx<'_>,
    sec: &Section<'_>,
    inherited_type: Option<EdsType>,
) -> Result<SubObject> {
    let name = sec.get("parametername").map_or("", |(v, _)| v).to_owned();
    let data_type = match sec.get("datatype") {
        Some((v, l)) => parse_unsigned(v)
            .and_then(|c| u16::try_from(c).ok())
            .and_then(EdsType::new)
            .ok_or_else(|| {
                ctx.err(
                    l,
                    sec.name,
                    "DataType",
                    format!("{v:?} is not a CiA 301 data type code (0x0001..=0x001B)"),
                )
            })?,
        None => inherited_type.ok_or_else(|| {
            ctx.err(
                sec.line,
                sec.name,
                "DataType",
                "missing (every value needs one)",
            )
        })?,
    };
    let access = match sec.get("accesstype") {
        Some((v, l)) => AccessType::parse(v).ok_or_else(|| {
            ctx.err(
                l,
                sec.name,
                "AccessType",
                format!("{v:?} is none of ro, wo, rw, rwr, rww, const"),
            )
        })?,
        None => {
            return Err(ctx.err(
                sec.line,
                sec.name,
                "AccessType",
                "missing (every value needs one)",
            ));
        }
    };
    let value = |key: &str, shown: &str, node_relative: bool| -> Result<Option<EdsValue>> {
        match sec.get(key) {
            Some((v, l)) => {
                parse_value(v, data_type, node_relative).map_err(|r| ctx.err(l, sec.name, shown, r))
            }
            None => Ok(None),
        }
    };
    let pdo_mapping = match sec.get("pdomapping") {
        None => false,
        Some((v, l)) => match v.trim() {
            "0" => false,
            "1" => true,
            _ => {
                return Err(ctx.err(l, sec.name, "PDOMapping", format!("{v:?} is not 0 or 1")));
            }
        },
    };
    Ok(SubObject {
        name,
        data_type,
        access,
        default: value("defaultvalue", "DefaultValue", true)?,
        parameter_value: value("parametervalue", "ParameterValue", true)?,
        pdo_mapping,
        low_limit: value("lowlimit", "LowLimit", false)?,
        high_limit: value("highlimit", "HighLimit", false)?,
        line: sec.line,
    })
}

/// `XXXX` or `XXXXsubYY` (hex) of a section name.
fn object_address(name: &str) -> Option<(u16, Option<u8>)> {
    let lower = name.to_ascii_lowercase();
    let (idx, sub) = match lower.split_once("sub") {
        Some((i, s)) => (i, Some(s)),
        None => (lower.as_str(), None),
    };
    if idx.len() != 4 || !idx.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    let index = u16::from_str_radix(idx, 16).ok()?;
    let sub = match sub {
        Some(s) if (1..=2).contains(&s.len()) && s.bytes().all(|b| b.is_ascii_hexdigit()) => {
            Some(u8::from_str_radix(s, 16).ok()?)
        }
        Some(_) => return None,
        None => None,
    };
    Some((index, sub))
}

impl DeviceDescription {
    /// Reads and parses `path` (at most [`MAX_EDS_BYTES`]).
    pub fn from_file(path: &Path) -> Result<Self> {
        use std::io::Read;
        let file = path.display().to_string();
        let io = |e: std::io::Error| Error::Eds {
            file: file.clone(),
            line: 0,
            section: String::new(),
            key: String::new(),
            reason: format!("cannot read the file: {e}"),
        };
        let meta = std::fs::metadata(path).map_err(io)?;
        if !meta.is_file() {
            return Err(io(std::io::Error::other("not a regular file")));
        }
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .map_err(io)?
            .take(MAX_EDS_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        if bytes.len() as u64 > MAX_EDS_BYTES {
            return Err(io(std::io::Error::other(format!(
                "larger than the {MAX_EDS_BYTES} bytes a device description may have"
            ))));
        }
        Self::parse(&String::from_utf8_lossy(&bytes), &file)
    }

    /// Parses the text of an EDS or DCF; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self> {
        let ctx = Ctx { file };
        let secs = sections(&ctx, text)?;
        let by_name: BTreeMap<String, &Section<'_>> = secs
            .iter()
            .map(|s| (s.name.to_ascii_lowercase(), s))
            .collect();
        let file_info = by_name
            .get("fileinfo")
            .map(|s| {
                s.keys
                    .iter()
                    .map(|(k, &(v, _, _))| (k.clone(), v.to_owned()))
                    .collect()
            })
            .unwrap_or_default();
        let Some(di) = by_name.get("deviceinfo") else {
            return Err(ctx.err(0, "DeviceInfo", "", "no [DeviceInfo] section"));
        };
        let number = |key: &str, shown: &str| -> Result<Option<u32>> {
            match di.get(key) {
                None => Ok(None),
                Some(("", _)) => Ok(None),
                Some((v, l)) => parse_unsigned(v)
                    .and_then(|x| u32::try_from(x).ok())
                    .map(Some)
                    .ok_or_else(|| {
                        ctx.err(l, di.name, shown, format!("{v:?} is not an UNSIGNED32"))
                    }),
            }
        };
        let mut baud_rates_kbit = Vec::new();
        for (k, &(v, l, shown)) in &di.keys {
            if let Some(rate) = k.strip_prefix("baudrate_") {
                let rate: u32 = rate.parse().map_err(|_| {
                    ctx.err(
                        l,
                        di.name,
                        shown,
                        "not BaudRate_<kbit/s> (e.g. BaudRate_1000)",
                    )
                })?;
                match v {
                    "1" => baud_rates_kbit.push(rate),
                    "0" => {}
                    _ => return Err(ctx.err(l, di.name, shown, format!("{v:?} is not 0 or 1"))),
                }
            }
        }
        baud_rates_kbit.sort_unstable();
        let text_of = |key: &str| di.get(key).map_or("", |(v, _)| v).to_owned();
        let device_info = DeviceInfo {
            vendor_name: text_of("vendorname"),
            vendor_number: number("vendornumber", "VendorNumber")?,
            product_name: text_of("productname"),
            product_number: number("productnumber", "ProductNumber")?,
            revision_number: number("revisionnumber", "RevisionNumber")?,
            baud_rates_kbit,
        };
        let mut objects = BTreeMap::new();
        for list in ["mandatoryobjects", "optionalobjects", "manufacturerobjects"] {
            let Some(s) = by_name.get(list) else { continue };
            let count = match s.get("supportedobjects") {
                Some((v, l)) => parse_unsigned(v)
                    .and_then(|n| usize::try_from(n).ok())
                    .filter(|&n| n <= 0x10000)
                    .ok_or_else(|| {
                        ctx.err(
                            l,
                            s.name,
                            "SupportedObjects",
                            format!("{v:?} is not a count"),
                        )
                    })?,
                None => {
                    return Err(ctx.err(s.line, s.name, "SupportedObjects", "missing"));
                }
            };
            for n in 1..=count {
                let Some((v, l)) = s.get(&n.to_string()) else {
                    return Err(ctx.err(
                        s.line,
                        s.name,
                        &n.to_string(),
                        format!("missing (SupportedObjects={count})"),
                    ));
                };
                let index = parse_unsigned(v)
                    .and_then(|i| u16::try_from(i).ok())
                    .ok_or_else(|| {
                        ctx.err(l, s.name, &n.to_string(), format!("{v:?} is not an index"))
                    })?;
                let Some(osec) = by_name.get(&format!("{index:04x}")) else {
                    return Err(ctx.err(
                        l,
                        s.name,
                        &n.to_string(),
                        format!("lists object 0x{index:04X} but there is no [{index:04X}] section"),
                    ));
                };
                if objects.contains_key(&index) {
                    return Err(ctx.err(
                        l,
                        s.name,
                        &n.to_string(),
                        format!("object 0x{index:04X} is listed twice"),
                    ));
                }
                objects.insert(index, object(&ctx, osec, index, &by_name)?);
            }
        }
        // Object sections that no list names: read too (real files are not always complete).
        for s in &secs {
            if let Some((index, None)) = object_address(s.name)
                && !objects.contains_key(&index)
            {
                objects.insert(index, object(&ctx, s, index, &by_name)?);
            }
        }
        // A sub-object section of an object that has none.
        for s in &secs {
            if let Some((index, Some(_))) = object_address(s.name)
                && !objects.contains_key(&index)
            {
                return Err(ctx.err(
                    s.line,
                    s.name,
                    "",
                    format!("sub-object of 0x{index:04X}, which has no [{index:04X}] section"),
                ));
            }
        }
        let commissioning = match by_name.get("devicecomissioning") {
            None => None,
            Some(s) => {
                let node_id = match s.get("nodeid") {
                    Some((v, l)) => Some(
                        parse_unsigned(v)
                            .and_then(|x| u8::try_from(x).ok())
                            .filter(|n| (1..=127).contains(n))
                            .ok_or_else(|| {
                                ctx.err(l, s.name, "NodeID", format!("{v:?} is not in 1..=127"))
                            })?,
                    ),
                    None => None,
                };
                let baudrate_kbit = match s.get("baudrate") {
                    Some((v, l)) => Some(
                        parse_unsigned(v)
                            .and_then(|x| u32::try_from(x).ok())
                            .ok_or_else(|| {
                                ctx.err(l, s.name, "Baudrate", format!("{v:?} is not kbit/s"))
                            })?,
                    ),
                    None => None,
                };
                Some(Commissioning {
                    node_id,
                    baudrate_kbit,
                })
            }
        };
        Ok(Self {
            file: file.to_owned(),
            file_info,
            device_info,
            objects,
            commissioning,
        })
    }

    /// The sub-object `index:sub` (a VAR's value is sub 0).
    pub fn sub(&self, index: u16, sub: u8) -> Option<&SubObject> {
        self.objects.get(&index)?.subs.get(&sub)
    }

    /// The value a device has at `index:sub`: the DCF's `ParameterValue`, else the
    /// `DefaultValue`, as an integer for the node (the DCF's `NodeID`, else `node`).
    pub fn int_value(&self, index: u16, sub: u8, node: u8) -> Option<i128> {
        let s = self.sub(index, sub)?;
        let node = self.commissioning.and_then(|c| c.node_id).unwrap_or(node);
        s.parameter_value
            .as_ref()
            .or(s.default.as_ref())?
            .int_for(node)
    }

    /// The identity the description names: device type (0x1000), vendor (`VendorNumber`, else
    /// 0x1018:1), product (`ProductNumber`, else 0x1018:2), revision (`RevisionNumber`, else
    /// 0x1018:3), supported modes 0x6502.
    pub fn identity(&self) -> Identity {
        let u32_of = |index, sub| {
            self.int_value(index, sub, 1)
                .and_then(|v| u32::try_from(v).ok())
        };
        let d = &self.device_info;
        Identity {
            device_type: u32_of(0x1000, 0),
            vendor: d.vendor_number.or_else(|| u32_of(0x1018, 1)),
            product: d.product_number.or_else(|| u32_of(0x1018, 2)),
            revision: d.revision_number.or_else(|| u32_of(0x1018, 3)),
            supported_modes: u32_of(0x6502, 0),
        }
    }
}

/// An object's section (with its sub-object sections).
fn object(
    ctx: &Ctx<'_>,
    sec: &Section<'_>,
    index: u16,
    by_name: &BTreeMap<String, &Section<'_>>,
) -> Result<Object> {
    let name = sec.get("parametername").map_or("", |(v, _)| v).to_owned();
    let object_type = match sec.get("objecttype") {
        None => ObjectType::Var,
        Some((v, l)) => match parse_unsigned(v) {
            Some(0x2) => ObjectType::Domain,
            Some(0x7) => ObjectType::Var,
            Some(0x8) => ObjectType::Array,
            Some(0x9) => ObjectType::Record,
            _ => {
                return Err(ctx.err(
                    l,
                    sec.name,
                    "ObjectType",
                    format!("{v:?} is none of 0x2 DOMAIN, 0x7 VAR, 0x8 ARRAY, 0x9 RECORD"),
                ));
            }
        },
    };
    let mut subs = BTreeMap::new();
    match object_type {
        ObjectType::Var => {
            subs.insert(0, sub_object(ctx, sec, None)?);
        }
        ObjectType::Domain => {
            subs.insert(0, sub_object(ctx, sec, Some(EdsType(0x0F)))?);
        }
        ObjectType::Array | ObjectType::Record => {
            let compact = match sec.get("compactsubobj") {
                None => 0,
                Some((v, l)) => parse_unsigned(v)
                    .and_then(|n| u8::try_from(n).ok())
                    .filter(|&n| n >= 1)
                    .ok_or_else(|| {
                        ctx.err(
                            l,
                            sec.name,
                            "CompactSubObj",
                            format!("{v:?} is not in 1..=254"),
                        )
                    })?,
            };
            if compact > 0 {
                let mut value = sub_object(ctx, sec, None)?;
                subs.insert(
                    0,
                    SubObject {
                        name: "Number of entries".to_owned(),
                        data_type: EdsType::U8,
                        access: AccessType::Ro,
                        default: Some(EdsValue::Int {
                            value: i128::from(compact),
                            plus_node_id: false,
                        }),
                        parameter_value: None,
                        pdo_mapping: false,
                        low_limit: None,
                        high_limit: None,
                        line: sec.line,
                    },
                );
                for s in 1..=compact {
                    value.name = format!("{name} {s}");
                    subs.insert(s, value.clone());
                }
            } else {
                let prefix = format!("{index:04x}sub");
                for (k, s) in by_name.range(prefix.clone()..) {
                    if !k.starts_with(&prefix) {
                        break;
                    }
                    let Some((_, Some(sub))) = object_address(s.name) else {
                        return Err(ctx.err(
                            s.line,
                            s.name,
                            "",
                            "not a sub-object section name (XXXXsubYY, hex)",
                        ));
                    };
                    if subs.insert(sub, sub_object(ctx, s, None)?).is_some() {
                        return Err(ctx.err(
                            s.line,
                            s.name,
                            "",
                            format!("sub-object {sub:#04X} given twice"),
                        ));
                    }
                }
                if let Some((v, l)) = sec.get("subnumber") {
                    let n = parse_unsigned(v).ok_or_else(|| {
                        ctx.err(l, sec.name, "SubNumber", format!("{v:?} is not a count"))
                    })?;
                    if n != subs.len() as u128 {
                        return Err(ctx.err(
                            l,
                            sec.name,
                            "SubNumber",
                            format!("is {n} but {} sub-object sections follow", subs.len()),
                        ));
                    }
                }
                if subs.is_empty() {
                    return Err(ctx.err(
                        sec.line,
                        sec.name,
                        "SubNumber",
                        "an ARRAY or RECORD without sub-objects",
                    ));
                }
            }
        }
    }
    Ok(Object {
        name,
        object_type,
        subs,
        line: sec.line,
    })
}

/// The identity a description names (see [`DeviceDescription::identity`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Identity {
    /// 0x1000 device type.
    pub device_type: Option<u32>,
    /// 0x1018:1 vendor id.
    pub vendor: Option<u32>,
    /// 0x1018:2 product code.
    pub product: Option<u32>,
    /// 0x1018:3 revision number (major in bits 16..31, minor in bits 0..15, CiA 301).
    pub revision: Option<u32>,
    /// 0x6502 supported drive modes.
    pub supported_modes: Option<u32>,
}

/// Bit 7 of 0x6502: cyclic synchronous position mode supported.
pub const SUPPORTED_MODE_CSP: u32 = 1 << 7;

/// CiA 402 in the low 16 bits of 0x1000.
pub const DEVICE_PROFILE_402: u32 = 402;

/// How the master uses an object of a drive (what [`DeviceDescription::check_drive`] checks).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectUse {
    /// Written by SDO at bring-up: must be present and writable.
    Write,
    /// Written at bring-up if the description says it is writable, else read and checked
    /// against the value that would have been written (0x60C2, fixed on some drives).
    WriteIfWritable,
    /// Read by SDO (bring-up or probe): must be present and readable.
    Read,
    /// Mapped into a TPDO (read cyclically): must be present with `PDOMapping=1`.
    Tpdo,
    /// Mapped into an RPDO (written cyclically): must be present with `PDOMapping=1`.
    Rpdo,
}

/// A thing wrong in a description for the way the master uses the device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DescriptionIssue {
    /// Object index (0 for the description as a whole).
    pub index: u16,
    /// Subindex.
    pub sub: u8,
    /// What is wrong.
    pub reason: String,
}

impl std::fmt::Display for DescriptionIssue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "object {:04X}:{:02X}: {}",
            self.index, self.sub, self.reason
        )
    }
}

impl DeviceDescription {
    /// Everything wrong with this description for a CiA 402 drive used as `uses` lists (each
    /// (index, sub, use, what the master uses it for)): a used object absent, a written one not
    /// writable, a read one not readable, a PDO-mapped one without `PDOMapping=1`; 0x1000 not a
    /// CiA 402 device; 0x6502 without cyclic synchronous position (bit 7); no vendor or product
    /// number to check the device against.
    pub fn check_drive(&self, uses: &[(u16, u8, ObjectUse, &str)]) -> Vec<DescriptionIssue> {
        let mut out = Vec::new();
        let mut issue = |index, sub, reason: String| {
            out.push(DescriptionIssue { index, sub, reason });
        };
        let id = self.identity();
        match id.device_type {
            None => issue(
                0x1000,
                0,
                "device type: absent or without DefaultValue".into(),
            ),
            Some(t) if t & 0xFFFF != DEVICE_PROFILE_402 => issue(
                0x1000,
                0,
                format!(
                    "device type DefaultValue {t:#010X} is not a CiA 402 drive (low 16 bits must be 402 = 0x0192)"
                ),
            ),
            Some(_) => {}
        }
        if let Some(m) = id.supported_modes
            && m & SUPPORTED_MODE_CSP == 0
        {
            issue(
                0x6502,
                0,
                format!(
                    "supported drive modes DefaultValue {m:#010X} lacks bit 7, cyclic synchronous position (the only mode clampd drives)"
                ),
            );
        }
        if id.vendor.is_none() {
            issue(
                0x1018,
                1,
                "no vendor id: neither [DeviceInfo] VendorNumber nor a 0x1018sub1 DefaultValue"
                    .into(),
            );
        }
        if id.product.is_none() {
            issue(
                0x1018,
                2,
                "no product code: neither [DeviceInfo] ProductNumber nor a 0x1018sub2 DefaultValue"
                    .into(),
            );
        }
        for &(index, sub, u, what) in uses {
            let Some(s) = self.sub(index, sub) else {
                let whence = if self.objects.contains_key(&index) {
                    "the object has no such sub-object"
                } else {
                    "absent from the description"
                };
                issue(index, sub, format!("{what}: {whence}"));
                continue;
            };
            let access = s.access.name();
            match u {
                ObjectUse::Write if !s.access.writable() => issue(
                    index,
                    sub,
                    format!("{what}: written at bring-up but AccessType={access}"),
                ),
                ObjectUse::WriteIfWritable if !s.access.readable() => issue(
                    index,
                    sub,
                    format!("{what}: read at bring-up but AccessType={access}"),
                ),
                ObjectUse::WriteIfWritable if !s.access.writable() && s.default.is_none() => issue(
                    index,
                    sub,
                    format!(
                        "{what}: AccessType={access} and no DefaultValue to plan the cycle with"
                    ),
                ),
                ObjectUse::Read if !s.access.readable() => issue(
                    index,
                    sub,
                    format!("{what}: read by the master but AccessType={access}"),
                ),
                ObjectUse::Tpdo | ObjectUse::Rpdo if !s.pdo_mapping => issue(
                    index,
                    sub,
                    format!("{what}: mapped into a PDO by the master but PDOMapping=0"),
                ),
                _ => {}
            }
        }
        out
    }

    /// Whether the description allows an SDO write of `index:sub` (present, writable).
    pub fn writable(&self, index: u16, sub: u8) -> bool {
        self.sub(index, sub).is_some_and(|s| s.access.writable())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINI: &str = "[FileInfo]\r\nFileName=mini.eds\r\n\r\n[DeviceInfo]\r\nVendorNumber=0x0C1A\r\nProductNumber=1026\r\nRevisionNumber=0x00010002\r\nBaudRate_1000=1\r\nBaudRate_500=1\r\nBaudRate_10=0\r\n\r\n; a comment\r\n[MandatoryObjects]\r\nSupportedObjects=2\r\n1=0x1000\r\n2=0x1018\r\n\r\n[OptionalObjects]\r\nsupportedobjects=1\r\n1=0x1400\r\n\r\n[1000]\r\nParameterName=Device type\r\nObjectType=0x7\r\nDataType=0x0007\r\nAccessType=ro\r\nDefaultValue=0x00020192\r\nPDOMapping=0\r\n\r\n[1018]\r\nParameterName=Identity\r\nObjectType=0x9\r\nSubNumber=2\r\n\r\n[1018sub0]\r\nParameterName=Count\r\nDataType=0x0005\r\nAccessType=const\r\nDefaultValue=1\r\n\r\n[1018SUB1]\r\nparametername=Vendor\r\nDATATYPE=0x0007\r\naccesstype=RO\r\nDefaultValue=0x0C1A\r\n\r\n[1400]\r\nParameterName=RPDO1\r\nObjectType=0x9\r\nSubNumber=2\r\n[1400sub0]\r\nDataType=0x0005\r\nAccessType=const\r\nDefaultValue=5\r\n[1400sub1]\r\nDataType=0x0007\r\nAccessType=rw\r\nDefaultValue=$NODEID+0x80000200\r\n";

    #[test]
    fn a_crlf_file_with_mixed_case_names_parses_with_its_identity_and_node_relative_values() {
        let d = DeviceDescription::parse(MINI, "mini.eds").expect("parses");
        assert_eq!(d.device_info.vendor_number, Some(0x0C1A));
        assert_eq!(d.device_info.product_number, Some(1026));
        assert_eq!(d.device_info.baud_rates_kbit, vec![500, 1000]);
        assert_eq!(
            d.file_info.get("filename").map(String::as_str),
            Some("mini.eds")
        );
        let id = d.identity();
        assert_eq!(id.device_type, Some(0x0002_0192));
        assert_eq!(id.revision, Some(0x0001_0002));
        let s = d.sub(0x1018, 1).expect("1018sub1");
        assert_eq!(s.access, AccessType::Ro);
        assert_eq!(s.data_type, EdsType::U32);
        assert_eq!(d.int_value(0x1400, 1, 5), Some(0x8000_0205));
        assert_eq!(d.objects[&0x1018].object_type, ObjectType::Record);
    }

    fn err_of(text: &str) -> Error {
        DeviceDescription::parse(text, "x.eds").expect_err("must be refused")
    }

    fn eds_fields(e: &Error) -> (usize, &str, &str, &str) {
        match e {
            Error::Eds {
                line,
                section,
                key,
                reason,
                ..
            } => (*line, section.as_str(), key.as_str(), reason.as_str()),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_duplicate_key_is_named_with_both_lines() {
        let e = err_of("[DeviceInfo]\nVendorNumber=1\nvendornumber=2\n");
        let (line, section, key, reason) = eds_fields(&e);
        assert_eq!((line, section, key), (3, "DeviceInfo", "vendornumber"));
        assert!(reason.contains("first on line 2"), "{reason}");
        assert_eq!(
            e.to_string(),
            "x.eds:3: [DeviceInfo] vendornumber: key given twice in the section (first on line 2)"
        );
    }

    #[test]
    fn numbers_are_decimal_hex_octal_or_node_relative() {
        let v = |s, t| parse_value(s, t, true);
        let int = |value, plus_node_id| {
            Ok(Some(EdsValue::Int {
                value,
                plus_node_id,
            }))
        };
        assert_eq!(v("12", EdsType::U8), int(12, false));
        assert_eq!(v("0x1F", EdsType::U8), int(31, false));
        assert_eq!(v("017", EdsType::U8), int(15, false));
        assert_eq!(v("0", EdsType::U8), int(0, false));
        assert_eq!(v("-3", EdsType::I8), int(-3, false));
        assert_eq!(v("$NODEID+0x180", EdsType::U32), int(0x180, true));
        assert_eq!(v("0x600+$nodeid", EdsType::U32), int(0x600, true));
        assert_eq!(v("", EdsType::U32), Ok(None));
        assert!(v("256", EdsType::U8).is_err());
        assert!(v("-129", EdsType::I8).is_err());
        assert!(v("08", EdsType::U8).is_err(), "8 is no octal digit");
        assert!(
            v("$NODEID+0xFF", EdsType::U8).is_err(),
            "0xFF + 127 overflows"
        );
        assert!(parse_value("$NODEID", EdsType::U8, false).is_err());
        // The largest integer there is, plus a node id: out of range, not an overflow.
        assert!(
            v(
                "$NODEID+170141183460469231731687303715884105727",
                EdsType(0x1B)
            )
            .is_err()
        );
        assert_eq!(
            v("0xFFFFFFFFFFFFFFFF", EdsType(0x1B)),
            int(u64::MAX.into(), false)
        );
        assert_eq!(v("1.5", EdsType(0x08)), Ok(Some(EdsValue::Real(1.5))));
        assert_eq!(
            v("clampd drive", EdsType(0x09)),
            Ok(Some(EdsValue::Text("clampd drive".into())))
        );
    }

    #[test]
    fn each_structural_defect_is_a_named_error() {
        let base = "[DeviceInfo]\nVendorNumber=1\n";
        for (text, line, key, needle) in [
            ("VendorNumber=1\n", 1, "VendorNumber=1", "before the first"),
            ("[DeviceInfo\n", 1, "", "must end with"),
            ("[FileInfo]\n", 0, "", "no [DeviceInfo]"),
            (
                "[DeviceInfo]\n[MandatoryObjects]\nSupportedObjects=1\n1=0x1000\n",
                4,
                "1",
                "no [1000] section",
            ),
            (
                "[DeviceInfo]\n[1000]\nDataType=0x0007\nAccessType=rx\n",
                4,
                "AccessType",
                "none of ro",
            ),
            (
                "[DeviceInfo]\n[1000]\nDataType=0x0E\nAccessType=ro\n",
                3,
                "DataType",
                "not a CiA 301",
            ),
            (
                "[DeviceInfo]\n[1000]\nAccessType=ro\n",
                2,
                "DataType",
                "missing",
            ),
            (
                "[DeviceInfo]\n[1000]\nDataType=7\nAccessType=ro\nPDOMapping=yes\n",
                5,
                "PDOMapping",
                "not 0 or 1",
            ),
            (
                "[DeviceInfo]\n[1018]\nObjectType=0x9\nSubNumber=2\n[1018sub0]\nDataType=5\nAccessType=ro\n",
                4,
                "SubNumber",
                "is 2 but 1",
            ),
            (
                "[DeviceInfo]\n[1018sub0]\nDataType=5\nAccessType=ro\n",
                2,
                "",
                "no [1018] section",
            ),
            ("[DeviceInfo]\n[deviceinfo]\n", 2, "", "section given twice"),
            (
                "[DeviceInfo]\nBaudRate_fast=1\n",
                2,
                "BaudRate_fast",
                "BaudRate_<kbit/s>",
            ),
        ] {
            let e = err_of(text);
            let (l, _, k, reason) = eds_fields(&e);
            assert_eq!((l, k), (line, key), "{text:?}: {e}");
            assert!(reason.contains(needle), "{text:?}: {e}");
        }
        assert!(DeviceDescription::parse(base, "x").is_ok());
    }

    #[test]
    fn compact_sub_objects_expand_to_a_count_and_n_entries() {
        let d = DeviceDescription::parse(
            "[DeviceInfo]\n[1016]\nObjectType=0x8\nCompactSubObj=2\nDataType=0x0007\nAccessType=rw\nDefaultValue=0\n",
            "x",
        )
        .expect("parses");
        let o = &d.objects[&0x1016];
        assert_eq!(o.subs.len(), 3);
        assert_eq!(d.int_value(0x1016, 0, 1), Some(2));
        assert_eq!(o.subs[&2].access, AccessType::Rw);
    }

    #[test]
    fn a_dcf_parameter_value_and_node_id_override_the_defaults() {
        let d = DeviceDescription::parse(
            "[DeviceInfo]\n[DeviceComissioning]\nNodeID=0x05\nBaudrate=1000\n[1017]\nDataType=0x0006\nAccessType=rw\nDefaultValue=0\nParameterValue=30\n[1014]\nDataType=7\nAccessType=ro\nDefaultValue=$NODEID+0x80\n",
            "x.dcf",
        )
        .expect("parses");
        assert_eq!(
            d.commissioning,
            Some(Commissioning {
                node_id: Some(5),
                baudrate_kbit: Some(1000)
            })
        );
        assert_eq!(d.int_value(0x1017, 0, 9), Some(30));
        assert_eq!(
            d.int_value(0x1014, 0, 9),
            Some(0x85),
            "the DCF's NodeID wins"
        );
    }

    #[test]
    fn truncated_and_garbage_input_never_panics() {
        let bytes = MINI.as_bytes();
        for n in 0..bytes.len() {
            let text = String::from_utf8_lossy(&bytes[..n]);
            let _ = DeviceDescription::parse(&text, "cut.eds");
        }
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let alphabet = b"[]=;\r\n0x$NODEID+-sub1018ObjectTypeDataTypeAccessTypeDefaultValue 7rwoc";
        for _ in 0..2000 {
            let mut s = String::new();
            for _ in 0..(x % 200) {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                s.push(char::from(alphabet[(x % alphabet.len() as u64) as usize]));
            }
            let _ = DeviceDescription::parse(&s, "garbage.eds");
            let _ = DeviceDescription::parse(&format!("[DeviceInfo]\n[1000]\n{s}"), "g.eds");
        }
    }
}
