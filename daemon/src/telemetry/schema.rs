//! Telemetry schema: ordered columns, each with a name and a unit.

use std::collections::HashMap;

use super::error::{ParseErrorKind, Result, TelemetryError};

/// The 14 joints in the project-wide order (`docs/CONVENTIONS.md`): left arm, then right arm.
pub const JOINT_NAMES: [&str; 14] = [
    "left_j1", "left_j2", "left_j3", "left_j4", "left_j5", "left_j6", "left_j7", "right_j1",
    "right_j2", "right_j3", "right_j4", "right_j5", "right_j6", "right_j7",
];

/// Name of a per-joint column: `joint_column("tau_l", "left_j6") == "tau_l_left_j6"`.
pub fn joint_column(prefix: &str, joint: &str) -> String {
    format!("{prefix}_{joint}")
}

/// One telemetry column: a name (`[A-Za-z0-9_]+`) and a unit (`-` for dimensionless). Its CSV
/// header cell is `name[unit]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Column {
    name: String,
    unit: String,
}

impl Column {
    /// A column, validated: the name is non-empty ASCII `[A-Za-z0-9_]`, the unit is non-empty
    /// printable text without `[`, `]`, `,`, `"` or whitespace (so the header cell parses back).
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Result<Self> {
        let name = name.into();
        let unit = unit.into();
        if name.is_empty() {
            return Err(TelemetryError::InvalidColumnName {
                name,
                reason: "empty",
            });
        }
        if !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
            return Err(TelemetryError::InvalidColumnName {
                name,
                reason: "only ASCII letters, digits and `_` are allowed",
            });
        }
        if unit.is_empty() {
            return Err(TelemetryError::InvalidUnit {
                name,
                unit,
                reason: "empty (use `-` for a dimensionless quantity)",
            });
        }
        if unit
            .chars()
            .any(|c| c.is_control() || c.is_whitespace() || matches!(c, '[' | ']' | ',' | '"'))
        {
            return Err(TelemetryError::InvalidUnit {
                name,
                unit,
                reason: "`[`, `]`, `,`, `\"`, whitespace and control characters are not allowed",
            });
        }
        Ok(Self { name, unit })
    }

    /// Parses a header cell `name[unit]`.
    pub fn parse_header(cell: &str) -> std::result::Result<Self, ParseErrorKind> {
        let bad = |reason: &str| ParseErrorKind::BadHeader {
            cell: cell.chars().take(80).collect(),
            reason: reason.to_owned(),
        };
        let Some(open) = cell.find('[') else {
            return Err(bad("expected `name[unit]`, no `[`"));
        };
        let Some(inner) = cell[open + 1..].strip_suffix(']') else {
            return Err(bad("expected `name[unit]`, no closing `]` at the end"));
        };
        Column::new(&cell[..open], inner).map_err(|e| bad(&e.to_string()))
    }

    /// The name, e.g. `squeeze`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The unit, e.g. `N`.
    pub fn unit(&self) -> &str {
        &self.unit
    }

    /// The CSV header cell, e.g. `squeeze[N]`.
    pub fn header(&self) -> String {
        format!("{}[{}]", self.name, self.unit)
    }
}

/// An ordered list of uniquely named columns, the first of which is `t[s]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    columns: Vec<Column>,
    index: HashMap<String, usize>,
}

impl Schema {
    /// A schema from columns; rejects an empty list, a first column other than `t[s]` and
    /// duplicate names.
    pub fn new(columns: Vec<Column>) -> Result<Self> {
        match columns.first() {
            Some(c) if c.name == "t" && c.unit == "s" => {}
            other => {
                return Err(TelemetryError::FirstColumnNotTime {
                    found: other.map(Column::header).unwrap_or_default(),
                });
            }
        }
        let mut index = HashMap::with_capacity(columns.len());
        for (i, c) in columns.iter().enumerate() {
            if let Some(first) = index.insert(c.name.clone(), i) {
                return Err(TelemetryError::DuplicateColumn {
                    name: c.name.clone(),
                    first: first + 1,
                    second: i + 1,
                });
            }
        }
        Ok(Self { columns, index })
    }

    /// A schema from `(name, unit)` pairs.
    pub fn from_pairs<'a>(pairs: impl IntoIterator<Item = (&'a str, &'a str)>) -> Result<Self> {
        let columns = pairs
            .into_iter()
            .map(|(n, u)| Column::new(n, u))
            .collect::<Result<Vec<_>>>()?;
        Self::new(columns)
    }

    /// The column-name contract the engine fills, in this order:
    /// `t[s]`, `phase[-]`, `squeeze[N]` (actual internal normal force), `squeeze_target[N]`
    /// (the optimal W*_r,dx of eq. (9) or the constant), `squeeze_cmd[N]` (after the PID of
    /// eq. (10)), `obj_x|y|z[m]` (object position estimate), `obj_d_x|y|z[m]` (desired),
    /// `tau_ext_<joint>[Nm]` (eq. (12) estimate of τ_ext), `tau_l_<joint>[Nm]` (eq. (12) estimate
    /// of the load torque τ_l), `q_<joint>[rad]`, `q_target_<joint>[rad]`, `qlim_hi_<joint>[rad]`,
    /// `step_us[us]`, the slip guard's `slip_floor[N]`, `slip_load[N]`, `slip_verified_load[N]`,
    /// `mu_hat_left|right[-]`, `slip_ratio_left|right[-]`, `slip_distance[m]`, `qd_<joint>[rad/s]`,
    /// `tau_motor_<joint>[Nm]` (torque from the motor current), `current_<joint>[A]`,
    /// `wrench_<side>_<axis>` (compensated, pad frame) and `wrench_<side>_raw_<axis>` (raw,
    /// sensor frame) for axes `fx fy fz [N]`, `tx ty tz [Nm]`; with `ground_truth` (simulation) also `gt_box_x|y|z[m]`,
    /// `gt_slip_left[m]`, `gt_slip_right[m]`, `gt_tau_ext_<joint>[Nm]`, `gt_squeeze[N]`.
    pub fn clampd(ground_truth: bool) -> Self {
        let mut pairs: Vec<(String, &str)> = vec![
            ("t".into(), "s"),
            ("phase".into(), "-"),
            ("squeeze".into(), "N"),
            ("squeeze_target".into(), "N"),
            ("squeeze_cmd".into(), "N"),
            ("obj_x".into(), "m"),
            ("obj_y".into(), "m"),
            ("obj_z".into(), "m"),
            ("obj_d_x".into(), "m"),
            ("obj_d_y".into(), "m"),
            ("obj_d_z".into(), "m"),
        ];
        for (prefix, unit) in [
            ("tau_ext", "Nm"),
            ("tau_l", "Nm"),
            ("q", "rad"),
            ("q_target", "rad"),
            ("qlim_hi", "rad"),
        ] {
            pairs.extend(JOINT_NAMES.iter().map(|j| (joint_column(prefix, j), unit)));
        }
        pairs.push(("step_us".into(), "us"));
        // The slip guard (`control::slip`): squeeze floor, carried and verified load, μ̂ and the
        // tangential/normal ratio per pad, the episode's slide estimate.
        pairs.extend([
            ("slip_floor".into(), "N"),
            ("slip_load".into(), "N"),
            ("slip_verified_load".into(), "N"),
            ("mu_hat_left".into(), "-"),
            ("mu_hat_right".into(), "-"),
            ("slip_ratio_left".into(), "-"),
            ("slip_ratio_right".into(), "-"),
            ("slip_distance".into(), "m"),
        ]);
        // What the observer and the F/T chain are debugged with: q̇ (the controller's), the
        // joint torque from the motor current (0x6078), the current itself, and per pad the
        // compensated wrench W_i (pad frame, what the controller uses) and the raw calibrated
        // reading W_s (sensor frame, before bias and tool weight).
        for (prefix, unit) in [("qd", "rad/s"), ("tau_motor", "Nm"), ("current", "A")] {
            pairs.extend(JOINT_NAMES.iter().map(|j| (joint_column(prefix, j), unit)));
        }
        for side in ["left", "right"] {
            for kind in ["", "_raw"] {
                for (axis, unit) in super::channels::WRENCH_AXES
                    .iter()
                    .zip(["N", "N", "N", "Nm", "Nm", "Nm"])
                {
                    pairs.push((format!("wrench_{side}{kind}_{axis}"), unit));
                }
            }
        }
        if ground_truth {
            pairs.extend([
                ("gt_box_x".into(), "m"),
                ("gt_box_y".into(), "m"),
                ("gt_box_z".into(), "m"),
                ("gt_slip_left".into(), "m"),
                ("gt_slip_right".into(), "m"),
            ]);
            pairs.extend(
                JOINT_NAMES
                    .iter()
                    .map(|j| (joint_column("gt_tau_ext", j), "Nm")),
            );
            pairs.push(("gt_squeeze".into(), "N"));
        }
        let columns = pairs
            .into_iter()
            .map(|(name, unit)| Column {
                name,
                unit: unit.to_owned(),
            })
            .collect();
        // The names above are valid and unique by construction; `new` re-checks them.
        match Self::new(columns) {
            Ok(s) => s,
            Err(e) => unreachable!("the built-in clampd schema is valid: {e}"),
        }
    }

    /// The columns, in order.
    pub fn columns(&self) -> &[Column] {
        &self.columns
    }

    /// Number of columns.
    pub fn len(&self) -> usize {
        self.columns.len()
    }

    /// Whether the schema has no column (never true for a constructed schema).
    pub fn is_empty(&self) -> bool {
        self.columns.is_empty()
    }

    /// Position of a column, by bare name (`squeeze`) or header (`squeeze[N]`; the unit must match).
    pub fn index_of(&self, name: &str) -> Option<usize> {
        if let Some(&i) = self.index.get(name) {
            return Some(i);
        }
        let open = name.find('[')?;
        let i = *self.index.get(&name[..open])?;
        (self.columns[i].header() == name).then_some(i)
    }

    /// The CSV header row (no line terminator): `t[s],phase[-],…`.
    pub fn header_line(&self) -> String {
        let mut s = String::new();
        for (i, c) in self.columns.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            s.push_str(&c.name);
            s.push('[');
            s.push_str(&c.unit);
            s.push(']');
        }
        s
    }
}
