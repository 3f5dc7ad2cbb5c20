//! The MCAP channels of a telemetry [`Schema`]: which column goes to which topic and field.
//!
//! The layout is derived from the schema's column names, so the channels, their JSON schemas, the
//! message writer and the reader all come from one definition (the row's columns) and cannot
//! disagree. Every column lands in exactly one channel:
//!
//! - `/joint_states` (shaped like `sensor_msgs/JointState`): `name`, `position` (`q_<joint>`),
//!   `velocity` (`qd_<joint>`), `effort` (`tau_motor_<joint>`, the torque from the motor current);
//!   present when all 14 `q_<joint>` columns are.
//! - `/wrench/<side>` and `/wrench/<side>/raw` (shaped like `geometry_msgs/WrenchStamped`): any
//!   complete group `<prefix>_fx … _tz` becomes topic `/<prefix with `_` as `/`>`.
//! - `/joints`: every other complete per-joint group `<prefix>_<joint>` as an array `<prefix>`
//!   over `name` (τ̂_ext, τ̂_l, targets, limits, currents …).
//! - `/ground_truth`: every column starting with `gt_` (simulation only), scalars and per-joint
//!   arrays.
//! - `/clamp`: every other column (`t`, phase, squeeze, object pose, slip guard …).

use std::fmt::Write as _;

use serde_json::{Value, json};

use super::format::write_value;
use super::schema::{JOINT_NAMES, Schema};

/// The six components of a wrench group, in column order: force x y z, torque x y z.
pub const WRENCH_AXES: [&str; 6] = ["fx", "fy", "fz", "tx", "ty", "tz"];

/// Topic of the run's events (`{start_s, end_s, label}`), one message per event.
pub const EVENTS_TOPIC: &str = "/events";
/// Topic of the recorder's drop notes (`{rows}`): rows lost to a full queue at that point.
pub const DROPPED_TOPIC: &str = "/telemetry/dropped";

const NJ: usize = JOINT_NAMES.len();

/// The JSON shape of one channel's messages.
// A handful of these are built once per file: their size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Shape {
    /// `sensor_msgs/JointState`: header, name, position, velocity, effort (empty when absent).
    JointState {
        position: [usize; NJ],
        velocity: Option<[usize; NJ]>,
        effort: Option<[usize; NJ]>,
    },
    /// `geometry_msgs/WrenchStamped`: header, wrench.force.{x,y,z}, wrench.torque.{x,y,z}.
    Wrench { cols: [usize; 6] },
    /// A flat object: scalar fields, then per-joint arrays (with `name` when there are any).
    Fields {
        scalars: Vec<(String, usize)>,
        arrays: Vec<(String, [usize; NJ])>,
    },
}

/// One MCAP channel derived from the schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSpec {
    topic: String,
    schema_name: &'static str,
    pub(crate) shape: Shape,
}

impl ChannelSpec {
    /// The topic, e.g. `/joint_states`.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The schema name, e.g. `clampd.JointState`.
    pub fn schema_name(&self) -> &'static str {
        self.schema_name
    }

    /// The columns this channel carries, in field order.
    pub fn columns(&self) -> Vec<usize> {
        match &self.shape {
            Shape::JointState {
                position,
                velocity,
                effort,
            } => position
                .iter()
                .chain(velocity.iter().flatten())
                .chain(effort.iter().flatten())
                .copied()
                .collect(),
            Shape::Wrench { cols } => cols.to_vec(),
            Shape::Fields { scalars, arrays } => scalars
                .iter()
                .map(|(_, c)| *c)
                .chain(arrays.iter().flat_map(|(_, a)| a.iter().copied()))
                .collect(),
        }
    }
}

/// The channels of a schema and, for every column, where its value sits in a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelLayout {
    channels: Vec<ChannelSpec>,
    /// Per column: (channel index, JSON pointer into the message, e.g. `/position/3`).
    pointers: Vec<(usize, String)>,
}

fn joint_group(schema: &Schema, prefix: &str) -> Option<[usize; NJ]> {
    let mut cols = [0; NJ];
    for (c, j) in cols.iter_mut().zip(JOINT_NAMES) {
        *c = schema.index_of(&format!("{prefix}_{j}"))?;
    }
    Some(cols)
}

fn wrench_group(schema: &Schema, prefix: &str) -> Option<[usize; 6]> {
    let mut cols = [0; 6];
    for (c, a) in cols.iter_mut().zip(WRENCH_AXES) {
        *c = schema.index_of(&format!("{prefix}_{a}"))?;
    }
    Some(cols)
}

impl ChannelLayout {
    /// The layout of `schema` (see the module documentation). Every column is in exactly one
    /// channel.
    pub fn new(schema: &Schema) -> Self {
        let n = schema.len();
        let mut taken = vec![false; n];
        let mut channels = Vec::new();
        let take = |cols: &[usize], taken: &mut Vec<bool>| {
            for &c in cols {
                taken[c] = true;
            }
        };
        // Candidate group prefixes, in column order.
        let mut joint_prefixes: Vec<String> = Vec::new();
        let mut wrench_prefixes: Vec<String> = Vec::new();
        for c in schema.columns() {
            let name = c.name();
            if let Some(p) = JOINT_NAMES
                .iter()
                .find_map(|j| name.strip_suffix(j).and_then(|p| p.strip_suffix('_')))
                && !joint_prefixes.iter().any(|q| q == p)
                && joint_group(schema, p).is_some()
            {
                joint_prefixes.push(p.to_owned());
            }
            if let Some(p) = WRENCH_AXES
                .iter()
                .find_map(|a| name.strip_suffix(a).and_then(|p| p.strip_suffix('_')))
                && !wrench_prefixes.iter().any(|q| q == p)
                && wrench_group(schema, p).is_some()
            {
                wrench_prefixes.push(p.to_owned());
            }
        }
        if let Some(position) = joint_group(schema, "q") {
            let velocity = joint_group(schema, "qd");
            let effort = joint_group(schema, "tau_motor");
            take(&position, &mut taken);
            for g in [velocity, effort].iter().flatten() {
                take(g, &mut taken);
            }
            channels.push(ChannelSpec {
                topic: "/joint_states".into(),
                schema_name: "clampd.JointState",
                shape: Shape::JointState {
                    position,
                    velocity,
                    effort,
                },
            });
        }
        for p in &wrench_prefixes {
            let Some(cols) = wrench_group(schema, p) else {
                continue;
            };
            if cols.iter().any(|&c| taken[c]) {
                continue;
            }
            take(&cols, &mut taken);
            channels.push(ChannelSpec {
                topic: format!("/{}", p.replace('_', "/")),
                schema_name: "clampd.WrenchStamped",
                shape: Shape::Wrench { cols },
            });
        }
        let arrays = |gt: bool, taken: &mut Vec<bool>| {
            let mut out = Vec::new();
            for p in &joint_prefixes {
                if p.starts_with("gt_") != gt {
                    continue;
                }
                if let Some(cols) = joint_group(schema, p)
                    && cols.iter().all(|&c| !taken[c])
                {
                    take(&cols, taken);
                    out.push((p.clone(), cols));
                }
            }
            out
        };
        let joints = arrays(false, &mut taken);
        let gt_arrays = arrays(true, &mut taken);
        let scalars = |gt: bool, taken: &mut Vec<bool>| {
            let mut out = Vec::new();
            for (i, c) in schema.columns().iter().enumerate() {
                if !taken[i] && c.name().starts_with("gt_") == gt {
                    taken[i] = true;
                    out.push((c.name().to_owned(), i));
                }
            }
            out
        };
        let clamp = scalars(false, &mut taken);
        let gt_scalars = scalars(true, &mut taken);
        if !joints.is_empty() {
            channels.push(ChannelSpec {
                topic: "/joints".into(),
                schema_name: "clampd.Joints",
                shape: Shape::Fields {
                    scalars: Vec::new(),
                    arrays: joints,
                },
            });
        }
        // `t` is never a gt_ column and is always present: /clamp always exists.
        channels.push(ChannelSpec {
            topic: "/clamp".into(),
            schema_name: "clampd.Clamp",
            shape: Shape::Fields {
                scalars: clamp,
                arrays: Vec::new(),
            },
        });
        if !gt_arrays.is_empty() || !gt_scalars.is_empty() {
            channels.push(ChannelSpec {
                topic: "/ground_truth".into(),
                schema_name: "clampd.GroundTruth",
                shape: Shape::Fields {
                    scalars: gt_scalars,
                    arrays: gt_arrays,
                },
            });
        }
        let mut pointers = vec![(usize::MAX, String::new()); n];
        for (k, ch) in channels.iter().enumerate() {
            let mut set = |c: usize, p: String| pointers[c] = (k, p);
            match &ch.shape {
                Shape::JointState {
                    position,
                    velocity,
                    effort,
                } => {
                    for (field, g) in [
                        ("position", Some(position)),
                        ("velocity", velocity.as_ref()),
                        ("effort", effort.as_ref()),
                    ] {
                        for (j, &c) in g.into_iter().flatten().enumerate() {
                            set(c, format!("/{field}/{j}"));
                        }
                    }
                }
                Shape::Wrench { cols } => {
                    for (i, &c) in cols.iter().enumerate() {
                        let part = if i < 3 { "force" } else { "torque" };
                        set(c, format!("/wrench/{part}/{}", ["x", "y", "z"][i % 3]));
                    }
                }
                Shape::Fields { scalars, arrays } => {
                    for (name, c) in scalars {
                        set(*c, format!("/{name}"));
                    }
                    for (name, g) in arrays {
                        for (j, &c) in g.iter().enumerate() {
                            set(c, format!("/{name}/{j}"));
                        }
                    }
                }
            }
        }
        // Every column was taken above: the scalar passes take whatever the groups left.
        debug_assert!(pointers.iter().all(|(k, _)| *k != usize::MAX));
        Self { channels, pointers }
    }

    /// The channels, in the order they are registered in a file.
    pub fn channels(&self) -> &[ChannelSpec] {
        &self.channels
    }

    /// Where column `col` sits: (channel index, JSON pointer into its messages).
    pub fn pointer(&self, col: usize) -> Option<(usize, &str)> {
        self.pointers.get(col).map(|(k, p)| (*k, p.as_str()))
    }

    /// The JSON schema (draft 2020-12) of channel `k`'s messages, with each field's unit and
    /// column in its description.
    pub fn json_schema(&self, schema: &Schema, k: usize) -> Value {
        let ch = &self.channels[k];
        let cols = schema.columns();
        let num = |c: usize| {
            json!({
                "type": ["number", "null"],
                "description":
                    format!("{} [{}] (null: not finite)", cols[c].name(), cols[c].unit()),
            })
        };
        let array = |g: &[usize; NJ], what: &str| {
            json!({
                "type": "array",
                "items": {"type": ["number", "null"]},
                "minItems": NJ, "maxItems": NJ,
                "description": format!(
                    "{what} [{}], per joint in `name` order (columns {}_<joint>)",
                    cols[g[0]].unit(),
                    cols[g[0]]
                        .name()
                        .trim_end_matches(JOINT_NAMES[0])
                        .trim_end_matches('_')
                ),
            })
        };
        let names = json!({
            "type": "array", "items": {"type": "string"},
            "description": "joint names, left arm j1…j7 then right arm j1…j7",
        });
        let header = json!({
            "type": "object",
            "properties": {
                "stamp": {
                    "type": "object",
                    "properties": {"sec": {"type": "integer"}, "nanosec": {"type": "integer"}},
                    "description": "the row's time t[s] (robot clock)",
                },
                "frame_id": {"type": "string"},
            },
        });
        let (title, properties) = match &ch.shape {
            Shape::JointState {
                position,
                velocity,
                effort,
            } => {
                let opt = |g: &Option<[usize; NJ]>, what: &str| match g {
                    Some(g) => array(g, what),
                    None => {
                        json!({
                            "type": "array",
                            "maxItems": 0,
                            "description": format!("{what}: not recorded"),
                        })
                    }
                };
                (
                    "sensor_msgs/JointState",
                    json!({
                        "header": header,
                        "name": names,
                        "position": array(position, "measured position"),
                        "velocity": opt(velocity, "joint velocity q̇"),
                        "effort": opt(effort, "joint torque from the motor current"),
                    }),
                )
            }
            Shape::Wrench { cols: w } => {
                let vec3 = |o: usize| {
                    json!({
                        "type": "object",
                        "properties": {"x": num(w[o]), "y": num(w[o + 1]), "z": num(w[o + 2])},
                    })
                };
                (
                    "geometry_msgs/WrenchStamped",
                    json!({
                        "header": header,
                        "wrench": {
                            "type": "object",
                            "properties": {"force": vec3(0), "torque": vec3(3)},
                        },
                    }),
                )
            }
            Shape::Fields { scalars, arrays } => {
                let mut props = serde_json::Map::new();
                if !arrays.is_empty() {
                    props.insert("name".into(), names);
                }
                for (name, c) in scalars {
                    props.insert(name.clone(), num(*c));
                }
                for (name, g) in arrays {
                    props.insert(name.clone(), array(g, name));
                }
                ("clampd telemetry fields", Value::Object(props))
            }
        };
        json!({
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": ch.schema_name,
            "description": format!("{} ({title})", ch.topic),
            "type": "object",
            "properties": properties,
        })
    }

    /// Writes channel `k`'s JSON message for `row` into `out` (cleared first). Non-finite values
    /// are written as `null` (JSON has no NaN or infinity).
    pub fn write_message(&self, k: usize, row: &[f64], out: &mut String) {
        out.clear();
        let ch = &self.channels[k];
        let t = row.first().copied().unwrap_or(0.0);
        let header = |out: &mut String| {
            let ns = time_ns(t);
            let _ = write!(
                out,
                "\"header\":{{\"stamp\":{{\"sec\":{},\"nanosec\":{}}},\"frame_id\":\"\"}}",
                ns / 1_000_000_000,
                ns % 1_000_000_000
            );
        };
        let names = |out: &mut String| {
            out.push_str("\"name\":[");
            for (i, j) in JOINT_NAMES.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push('"');
                out.push_str(j);
                out.push('"');
            }
            out.push(']');
        };
        let array = |out: &mut String, g: Option<&[usize; NJ]>| {
            out.push('[');
            for (i, &c) in g.into_iter().flatten().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                json_number(out, row[c]);
            }
            out.push(']');
        };
        out.push('{');
        match &ch.shape {
            Shape::JointState {
                position,
                velocity,
                effort,
            } => {
                header(out);
                out.push(',');
                names(out);
                out.push_str(",\"position\":");
                array(out, Some(position));
                out.push_str(",\"velocity\":");
                array(out, velocity.as_ref());
                out.push_str(",\"effort\":");
                array(out, effort.as_ref());
            }
            Shape::Wrench { cols } => {
                header(out);
                out.push_str(",\"wrench\":{");
                for (i, &c) in cols.iter().enumerate() {
                    match i {
                        0 => out.push_str("\"force\":{\"x\":"),
                        3 => out.push_str("},\"torque\":{\"x\":"),
                        1 | 4 => out.push_str(",\"y\":"),
                        _ => out.push_str(",\"z\":"),
                    }
                    json_number(out, row[c]);
                }
                out.push_str("}}");
            }
            Shape::Fields { scalars, arrays } => {
                let mut first = true;
                let mut sep = |out: &mut String| {
                    if !first {
                        out.push(',');
                    }
                    first = false;
                };
                if !arrays.is_empty() {
                    sep(out);
                    names(out);
                }
                for (name, c) in scalars {
                    sep(out);
                    let _ = write!(out, "\"{name}\":");
                    json_number(out, row[*c]);
                }
                for (name, g) in arrays {
                    sep(out);
                    let _ = write!(out, "\"{name}\":");
                    array(out, Some(g));
                }
            }
        }
        out.push('}');
    }
}

/// A JSON number in the shortest round-trip form, `null` for NaN and infinities.
fn json_number(out: &mut String, x: f64) {
    if x.is_finite() {
        write_value(out, x);
    } else {
        out.push_str("null");
    }
}

/// The MCAP timestamp (ns) of a row time `t` (s): rounded, negative and NaN to 0, saturated.
pub fn time_ns(t: f64) -> u64 {
    if t.is_nan() || t <= 0.0 {
        return 0;
    }
    // `as` saturates at u64::MAX.
    (t * 1e9).round() as u64
}

/// Schema name of the `/events` channel: its messages are shaped like Foxglove's `foxglove.Log`
/// (so Foxglove Studio's Log panel lists the run's events) and carry clampd's event fields.
pub const EVENTS_SCHEMA_NAME: &str = "foxglove.Log";

/// The JSON schema of the `/events` channel.
pub(crate) fn events_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": EVENTS_SCHEMA_NAME,
        "description": "an instant (end_s null) or a window of the run, on the t[s] axis, shaped \
            like foxglove.Log",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                "description": "start_s (robot clock)",
            },
            "level": {
                "type": "integer",
                "description": "foxglove.Log level: 4 (ERROR) for a label starting with `fault`, \
                    3 (WARNING) with `warning`, else 2 (INFO)",
            },
            "message": {"type": "string", "description": "the label"},
            "name": {"type": "string", "description": "`clampd`"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
            "start_s": {"type": "number", "description": "start or instant [s]"},
            "end_s": {
                "type": ["number", "null"],
                "description": "end of a window [s], null for an instant",
            },
            "label": {"type": "string"},
        },
    })
}

/// The JSON schema of the drop-note channel.
pub(crate) fn dropped_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "clampd.Dropped",
        "description": "rows the recorder dropped here because its queue was full",
        "type": "object",
        "properties": {"rows": {"type": "integer"}},
    })
}
