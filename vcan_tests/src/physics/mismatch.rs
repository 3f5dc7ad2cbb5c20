//! Deliberate model mismatch: the emulator's "true" robot differs from the URDF the controller uses.
//!
//! Link masses and centres of mass are edited in a copy of the `urdf_rs::Robot` before the emulator's
//! [`control::model::Model`] is built from it. Joint friction and torque constants are mismatched through
//! the emulator's [`super::DriveParams`] (the controller keeps its own configured values), sensor bias drift
//! through [`super::FtParams`].

use crate::error::{EmulatorError, Result, finite, positive};

/// Edits applied to the URDF before building the emulator's model.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelMismatch {
    /// Factor on every moving link's mass and inertia (1 = none). Default 1.
    pub mass_scale: Option<f64>,
    /// Per-link mass (and inertia) factor, applied after `mass_scale`.
    pub link_mass_scale: Vec<LinkScale>,
    /// Per-link centre-of-mass offset (m, in the link frame), added to the URDF's inertial origin.
    pub com_offset: Vec<LinkOffset>,
}

/// A mass factor for one link.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkScale {
    /// URDF link name, e.g. `left_link4`.
    pub link: String,
    /// Factor on mass and inertia.
    pub scale: f64,
}

/// A centre-of-mass offset for one link.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkOffset {
    /// URDF link name.
    pub link: String,
    /// Offset (m) in the link frame.
    pub offset: [f64; 3],
}

impl ModelMismatch {
    /// Whether the mismatch changes anything.
    pub fn is_identity(&self) -> bool {
        self.mass_scale.is_none_or(|s| s == 1.0)
            && self.link_mass_scale.is_empty()
            && self.com_offset.is_empty()
    }

    /// Applies the edits to `robot` in place. Links without mass (frame links) are left alone by
    /// `mass_scale`; unknown link names are errors.
    pub fn apply(&self, robot: &mut urdf_rs::Robot) -> Result<()> {
        if let Some(s) = self.mass_scale {
            positive("mismatch.mass_scale", s)?;
            for l in robot.links.iter_mut() {
                scale_link(l, s);
            }
        }
        for ls in &self.link_mass_scale {
            positive(&format!("mismatch.link_mass_scale[{}]", ls.link), ls.scale)?;
            let l = find(robot, &ls.link)?;
            scale_link(l, ls.scale);
        }
        for lo in &self.com_offset {
            for v in lo.offset {
                finite(&format!("mismatch.com_offset[{}]", lo.link), v)?;
            }
            let l = find(robot, &lo.link)?;
            for k in 0..3 {
                l.inertial.origin.xyz.0[k] += lo.offset[k];
            }
        }
        Ok(())
    }
}

fn find<'a>(robot: &'a mut urdf_rs::Robot, name: &str) -> Result<&'a mut urdf_rs::Link> {
    robot
        .links
        .iter_mut()
        .find(|l| l.name == name)
        .ok_or_else(|| EmulatorError::UnknownLink {
            link: name.to_string(),
        })
}

fn scale_link(l: &mut urdf_rs::Link, s: f64) {
    let i = &mut l.inertial;
    i.mass.value *= s;
    i.inertia.ixx *= s;
    i.inertia.ixy *= s;
    i.inertia.ixz *= s;
    i.inertia.iyy *= s;
    i.inertia.iyz *= s;
    i.inertia.izz *= s;
}
