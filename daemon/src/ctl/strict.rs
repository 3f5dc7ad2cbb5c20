//! Strict parsing of one request line.
//!
//! serde_json alone is too lenient for a command channel: of two equal keys it keeps the last
//! (`{"cmd":"status","cmd":"clamp"}` would clamp), and a derived `Deserialize` of an internally
//! tagged enum ignores keys next to the tag of a unit variant. So the line is first read into a
//! [`Json`] tree by a deserializer that refuses a repeated key (after unescaping, so `"c\u006dd"`
//! is `cmd`) and nesting deeper than [`MAX_DEPTH`], and the request is then built by hand from that
//! tree: every key is known, every required key present, every value of the right type. Each
//! refusal has an [`ErrorCode`] and a message that names the key or the value (quoted values are
//! cut at [`MAX_QUOTED`] characters, so an error reply stays small whatever the request).

use std::cell::RefCell;
use std::fmt;

use serde::de::{self, DeserializeSeed, MapAccess, SeqAccess, Visitor};

use super::protocol::{ErrorCode, RecordAction, Request};
use control::MAX_EXPECTED_MASS_KG;

/// Deepest nesting of arrays and objects accepted (a request needs 2: `{"position":[…]}`).
pub const MAX_DEPTH: usize = 8;

/// Longest piece of the request quoted in an error message, in characters.
pub const MAX_QUOTED: usize = 40;

/// The commands, as spelt on the wire.
pub const COMMANDS: [&str; 10] = [
    "status",
    "clamp",
    "release",
    "hold",
    "move_object",
    "tare_object",
    "expect_load",
    "set_squeeze",
    "reset_fault",
    "record",
];

/// A refused request: the code and the message for people.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// What is wrong, by name.
    pub code: ErrorCode,
    /// What is wrong, naming the key or the value.
    pub message: String,
}

fn refuse<T>(code: ErrorCode, message: impl Into<String>) -> Result<T, Refusal> {
    Err(Refusal {
        code,
        message: message.into(),
    })
}

/// `s` in quotes, cut at [`MAX_QUOTED`] characters, control characters escaped.
pub fn quoted(s: &str) -> String {
    let mut out = String::with_capacity(MAX_QUOTED + 8);
    out.push('"');
    for (i, c) in s.chars().enumerate() {
        if i == MAX_QUOTED {
            out.push('…');
            break;
        }
        out.extend(c.escape_debug());
    }
    out.push('"');
    out
}

/// A JSON value whose objects keep their keys in order and have no key twice.
#[derive(Debug, Clone, PartialEq)]
pub enum Json {
    /// `null`.
    Null,
    /// `true` / `false`.
    Bool(bool),
    /// Any number (JSON numbers are finite).
    Number(f64),
    /// A string.
    String(String),
    /// An array.
    Array(Vec<Json>),
    /// An object, keys unique.
    Object(Vec<(String, Json)>),
}

impl Json {
    fn type_name(&self) -> &'static str {
        match self {
            Json::Null => "null",
            Json::Bool(_) => "a boolean",
            Json::Number(_) => "a number",
            Json::String(_) => "a string",
            Json::Array(_) => "an array",
            Json::Object(_) => "an object",
        }
    }
}

/// A problem the tree builder found, kept aside because serde's error only carries text.
type Found = RefCell<Option<Refusal>>;

struct Seed<'a> {
    depth: usize,
    found: &'a Found,
}

impl Seed<'_> {
    fn fail<E: de::Error>(&self, code: ErrorCode, message: String) -> E {
        let text = message.clone();
        self.found
            .borrow_mut()
            .get_or_insert(Refusal { code, message });
        E::custom(text)
    }

    fn nested(&self) -> Seed<'_> {
        Seed {
            depth: self.depth + 1,
            found: self.found,
        }
    }
}

impl<'de> DeserializeSeed<'de> for Seed<'_> {
    type Value = Json;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Json, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Seed<'_> {
    type Value = Json;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_unit<E>(self) -> Result<Json, E> {
        Ok(Json::Null)
    }
    fn visit_bool<E>(self, v: bool) -> Result<Json, E> {
        Ok(Json::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Json, E> {
        Ok(Json::Number(v as f64))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Json, E> {
        Ok(Json::Number(v as f64))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Json, E> {
        if v.is_finite() {
            Ok(Json::Number(v))
        } else {
            Err(self.fail(
                ErrorCode::NumberOutOfRange,
                format!("number {v} is not finite"),
            ))
        }
    }
    fn visit_str<E>(self, v: &str) -> Result<Json, E> {
        Ok(Json::String(v.to_owned()))
    }
    fn visit_string<E>(self, v: String) -> Result<Json, E> {
        Ok(Json::String(v))
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Json, A::Error> {
        if self.depth >= MAX_DEPTH {
            return Err(self.fail(
                ErrorCode::TooDeep,
                format!("arrays and objects nested deeper than {MAX_DEPTH} levels"),
            ));
        }
        let mut items = Vec::new();
        while let Some(v) = seq.next_element_seed(self.nested())? {
            items.push(v);
        }
        Ok(Json::Array(items))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Json, A::Error> {
        if self.depth >= MAX_DEPTH {
            return Err(self.fail(
                ErrorCode::TooDeep,
                format!("arrays and objects nested deeper than {MAX_DEPTH} levels"),
            ));
        }
        let mut fields: Vec<(String, Json)> = Vec::new();
        while let Some(key) = map.next_key::<String>()? {
            if fields.iter().any(|(k, _)| *k == key) {
                return Err(self.fail(
                    ErrorCode::DuplicateKey,
                    format!("key {} appears more than once", quoted(&key)),
                ));
            }
            let value = map.next_value_seed(self.nested())?;
            fields.push((key, value));
        }
        Ok(Json::Object(fields))
    }
}

/// Reads one line of JSON text into a [`Json`] tree, strictly.
pub fn parse_json(text: &str) -> Result<Json, Refusal> {
    let found = Found::default();
    let mut de = serde_json::Deserializer::from_str(text);
    let tree = Seed {
        depth: 0,
        found: &found,
    }
    .deserialize(&mut de);
    let tree = match tree {
        Ok(t) => t,
        Err(e) => {
            if let Some(r) = found.into_inner() {
                return Err(r);
            }
            let msg = e.to_string();
            let (code, what) = if msg.starts_with("number out of range") {
                (ErrorCode::NumberOutOfRange, "a number beyond ±1.8e308")
            } else if msg.starts_with("recursion limit exceeded") {
                (ErrorCode::TooDeep, "nested too deep")
            } else {
                (ErrorCode::MalformedJson, "not valid JSON")
            };
            return refuse(code, format!("{what}: {msg}"));
        }
    };
    if let Err(e) = de.end() {
        return refuse(
            ErrorCode::TrailingData,
            format!("text after the request object: {e}"),
        );
    }
    Ok(tree)
}

/// Parses one request line (without its newline) into a request.
pub fn parse_request(text: &str) -> Result<Request, Refusal> {
    let text = text.trim_matches(|c| c == ' ' || c == '\t' || c == '\r' || c == '\n');
    if text.is_empty() {
        return refuse(ErrorCode::EmptyRequest, "empty request line");
    }
    let Json::Object(fields) = parse_json(text)? else {
        return refuse(
            ErrorCode::NotAnObject,
            "a request is a JSON object with a \"cmd\" key",
        );
    };
    let get = |key: &str| fields.iter().find(|(k, _)| k == key).map(|(_, v)| v);
    let cmd = match get("cmd") {
        None => return refuse(ErrorCode::MissingKey, "missing key \"cmd\""),
        Some(Json::String(s)) => s.as_str(),
        Some(other) => {
            return refuse(
                ErrorCode::WrongType,
                format!("\"cmd\" must be a string, not {}", other.type_name()),
            );
        }
    };
    let (keys, required): (&[&str], &[&str]) = match cmd {
        "status" | "clamp" | "release" | "hold" | "tare_object" | "reset_fault" => (&[], &[]),
        "move_object" => (&["position", "rpy"], &["position"]),
        "expect_load" => (&["mass_kg"], &["mass_kg"]),
        "set_squeeze" => (&["mode"], &["mode"]),
        "record" => (&["action"], &["action"]),
        other => {
            return refuse(
                ErrorCode::UnknownCommand,
                format!(
                    "unknown command {} (one of {})",
                    quoted(other),
                    COMMANDS.join(", ")
                ),
            );
        }
    };
    if let Some((k, _)) = fields
        .iter()
        .find(|(k, _)| k != "cmd" && !keys.contains(&k.as_str()))
    {
        let allowed = if keys.is_empty() {
            "it takes no other key".to_owned()
        } else {
            format!("it takes {}", keys.join(", "))
        };
        return refuse(
            ErrorCode::UnknownKey,
            format!("unknown key {} for {cmd}: {allowed}", quoted(k)),
        );
    }
    if let Some(k) = required.iter().find(|k| get(k).is_none()) {
        return refuse(
            ErrorCode::MissingKey,
            format!("missing key \"{k}\" for {cmd}"),
        );
    }
    let choice = |key: &str, options: &[&str]| -> Result<usize, Refusal> {
        match get(key) {
            Some(Json::String(s)) => options.iter().position(|o| o == s).map_or_else(
                || {
                    refuse(
                        ErrorCode::BadValue,
                        format!(
                            "{cmd}.{key} = {}: must be one of {}",
                            quoted(s),
                            options.join(", ")
                        ),
                    )
                },
                Ok,
            ),
            Some(other) => refuse(
                ErrorCode::WrongType,
                format!("{cmd}.{key} must be a string, not {}", other.type_name()),
            ),
            None => refuse(ErrorCode::MissingKey, format!("missing key \"{key}\"")),
        }
    };
    Ok(match cmd {
        "status" => Request::Status,
        "clamp" => Request::Clamp,
        "release" => Request::Release,
        "hold" => Request::Hold,
        "tare_object" => Request::TareObject,
        "reset_fault" => Request::ResetFault,
        "expect_load" => Request::ExpectLoad {
            mass_kg: match get("mass_kg") {
                Some(Json::Number(x))
                    if x.is_finite() && (0.0..=MAX_EXPECTED_MASS_KG).contains(x) =>
                {
                    *x
                }
                Some(Json::Number(x)) => {
                    return refuse(
                        ErrorCode::NumberOutOfRange,
                        format!(
                            "expect_load.mass_kg = {x}: must be within [0, {MAX_EXPECTED_MASS_KG}] kg"
                        ),
                    );
                }
                Some(other) => {
                    return refuse(
                        ErrorCode::WrongType,
                        format!(
                            "expect_load.mass_kg must be a number, not {}",
                            other.type_name()
                        ),
                    );
                }
                None => return refuse(ErrorCode::MissingKey, "missing key \"mass_kg\""),
            },
        },
        "move_object" => Request::MoveObject {
            position: vec3(get("position"), "move_object.position")?.unwrap_or_default(),
            rpy: vec3(get("rpy"), "move_object.rpy")?,
        },
        "set_squeeze" => Request::SetSqueeze {
            mode: match choice("mode", &["optimized", "constant"])? {
                0 => control::config::ForceMode::Optimized,
                _ => control::config::ForceMode::Constant,
            },
        },
        _ => Request::Record {
            action: match choice("action", &["start", "stop"])? {
                0 => RecordAction::Start,
                _ => RecordAction::Stop,
            },
        },
    })
}

/// An optional array of exactly three finite numbers.
fn vec3(v: Option<&Json>, key: &str) -> Result<Option<[f64; 3]>, Refusal> {
    let Some(v) = v else { return Ok(None) };
    let wrong = |what: String| {
        refuse(
            ErrorCode::WrongType,
            format!("{key} must be an array of 3 numbers, not {what}"),
        )
    };
    let Json::Array(items) = v else {
        return wrong(v.type_name().to_owned());
    };
    if items.len() != 3 {
        return wrong(format!("{} element(s)", items.len()));
    }
    let mut out = [0.0; 3];
    for (i, item) in items.iter().enumerate() {
        match item {
            Json::Number(x) if x.is_finite() => out[i] = *x,
            Json::Number(x) => {
                return refuse(
                    ErrorCode::NumberOutOfRange,
                    format!("{key}[{i}] = {x} is not finite"),
                );
            }
            other => {
                return refuse(
                    ErrorCode::WrongType,
                    format!("{key}[{i}] must be a number, not {}", other.type_name()),
                );
            }
        }
    }
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn code(line: &str) -> ErrorCode {
        parse_request(line).expect_err(line).code
    }

    #[test]
    fn a_repeated_key_is_refused_even_when_spelt_with_escapes() {
        // Before: serde_json kept the last `cmd`, so this line clamped (state hold → approach).
        let r = parse_request(r#"{"cmd":"status","cmd":"clamp"}"#).expect_err("duplicate");
        assert_eq!(r.code, ErrorCode::DuplicateKey);
        assert!(r.message.contains("\"cmd\""), "{}", r.message);
        assert_eq!(
            code(r#"{"cmd":"status","c\u006dd":"clamp"}"#),
            ErrorCode::DuplicateKey
        );
        assert_eq!(
            code(r#"{"cmd":"move_object","position":[0.5,0,0.3],"position":[9,9,9]}"#),
            ErrorCode::DuplicateKey
        );
    }

    #[test]
    fn keys_types_and_values_are_checked_by_name() {
        assert_eq!(code(r#"{"cmd":"clamp","force":1}"#), ErrorCode::UnknownKey);
        assert_eq!(code(r#"{"position":[1,2,3]}"#), ErrorCode::MissingKey);
        assert_eq!(code(r#"{"cmd":"move_object"}"#), ErrorCode::MissingKey);
        assert_eq!(code(r#"{"cmd":7}"#), ErrorCode::WrongType);
        assert_eq!(code(r#"{"cmd":"explode"}"#), ErrorCode::UnknownCommand);
        assert_eq!(
            code(r#"{"cmd":"record","action":"pause"}"#),
            ErrorCode::BadValue
        );
        assert_eq!(
            code(r#"{"cmd":"move_object","position":[1,2,1e400]}"#),
            ErrorCode::NumberOutOfRange
        );
        assert_eq!(code(r#"{"cmd":"status"} {}"#), ErrorCode::TrailingData);
        assert_eq!(code(&"[".repeat(200)), ErrorCode::TooDeep);
        assert_eq!(code("  "), ErrorCode::EmptyRequest);
        assert_eq!(code("[1]"), ErrorCode::NotAnObject);
        assert_eq!(code("NaN"), ErrorCode::MalformedJson);
    }

    #[test]
    fn error_messages_stay_short_whatever_the_request() {
        let long = format!(r#"{{"cmd":"{}"}}"#, "x".repeat(100_000));
        let r = parse_request(&long).expect_err("long");
        assert_eq!(r.code, ErrorCode::UnknownCommand);
        assert!(r.message.len() < 300, "{} bytes", r.message.len());
        let key = format!(r#"{{"cmd":"clamp","{}":1}}"#, "k".repeat(100_000));
        assert!(parse_request(&key).expect_err("key").message.len() < 300);
    }

    #[test]
    fn key_order_and_whitespace_do_not_matter() {
        assert_eq!(
            parse_request(" {\"position\" : [0.5, 0, 0.3], \"cmd\" : \"move_object\"}\r\n"),
            Ok(Request::MoveObject {
                position: [0.5, 0.0, 0.3],
                rpy: None
            })
        );
    }
}
