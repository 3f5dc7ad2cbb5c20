//! Building a [`Model`] from a URDF: tree validation, fixed-joint merging, inertial checks.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Matrix3, SVector, SymmetricEigen, Vector3};
use urdf_rs::JointType;

use crate::error::ModelError;
use crate::spatial::{SpatialInertia, rpy_matrix};

/// Joint limits from the URDF `<limit>` elements, in joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits<const N: usize> {
    /// Lower position limits, rad.
    pub lower: SVector<f64, N>,
    /// Upper position limits, rad.
    pub upper: SVector<f64, N>,
    /// Velocity limits (symmetric), rad/s.
    pub velocity: SVector<f64, N>,
    /// Effort limits (symmetric), N·m.
    pub effort: SVector<f64, N>,
}

/// Handle of a frame (one per URDF link, fixed ones included), obtained from [`Model::frame`].
///
/// It is an index into the model that issued it; use it only with that model (or one built from
/// the same URDF tree, e.g. the emulator's model with edited masses).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameId(pub(crate) usize);

/// One URDF link as a frame: which moving body carries it and where.
#[derive(Debug, Clone)]
pub(crate) struct Frame {
    pub name: String,
    /// Moving body (= index of the revolute joint whose child body it belongs to); `None`: base.
    pub body: Option<usize>,
    /// Placement of the link frame in the body frame.
    pub rot: Matrix3<f64>,
    pub pos: Vector3<f64>,
    /// Inertia of the link and everything fixed below it, in the link frame (see `tool_inertial`).
    pub tool: SpatialInertia,
}

/// The robot's kinematic tree and inertias: immutable after construction (except gravity).
///
/// `N` is the number of actuated (revolute) joints. Bodies are numbered like the joints: body
/// `i` is everything rigidly attached to the child link of joint `i`, fixed-joint children merged
/// in. Joints are numbered in depth-first order of the URDF tree, children in the order the
/// URDF declares their joints; for `config/robot/dual_arm.urdf` this is the order of
/// `docs/CONVENTIONS.md` (`left_j1..left_j7, right_j1..right_j7`), which
/// [`Model::dual_arm_from_urdf_file`] checks.
#[derive(Debug, Clone)]
pub struct Model<const N: usize> {
    pub(crate) joint_names: Vec<String>,
    /// Parent body of each body (`None`: the fixed base). `parent[i] < i`.
    pub(crate) parent: [Option<usize>; N],
    /// Joint frame in the parent body frame (at q = 0).
    pub(crate) tree_rot: [Matrix3<f64>; N],
    pub(crate) tree_pos: [Vector3<f64>; N],
    /// Unit joint axis in the body (= joint) frame.
    pub(crate) axis: [Vector3<f64>; N],
    /// Body mass, centre of mass and inertia about it, in the body frame (fixed children merged).
    pub(crate) body_mass: [f64; N],
    pub(crate) body_com: [Vector3<f64>; N],
    pub(crate) body_inertia: [Matrix3<f64>; N],
    pub(crate) limits: JointLimits<N>,
    pub(crate) frames: Vec<Frame>,
    pub(crate) frame_index: HashMap<String, usize>,
    pub(crate) gravity: Vector3<f64>,
    /// Identity of this model's tree and inertias, so that a [`crate::Data`] filled by another
    /// model is never mistaken for this one's cache (clones share it: they are identical).
    pub(crate) id: u64,
}

static NEXT_MODEL_ID: AtomicU64 = AtomicU64::new(1);

/// The dual-arm robot of `config/robot/dual_arm.urdf`: 14 revolute joints.
pub type DualArmModel = Model<14>;

/// Relative tolerance for the inertia checks (URDFs carry 6 significant digits).
const INERTIA_RTOL: f64 = 1e-9;

/// Largest URDF file read, bytes (the robot's is 8 KB; meshes are separate files).
pub const MAX_URDF_BYTES: u64 = 4 << 20;

/// Deepest element nesting accepted in a URDF (a URDF is `robot > link > inertial > origin`,
/// four levels). urdf-rs parses recursively: a file nested 30 000 deep overflows the stack, so
/// the depth is checked first by [`check_xml_depth`], without recursion.
pub const MAX_XML_DEPTH: usize = 32;

/// Deepest kinematic tree accepted, in joints from the root (the dual arm has 10).
pub const MAX_TREE_DEPTH: usize = 64;

/// Reads a URDF file with a size bound; refuses anything but a regular file (`/dev/zero`, a
/// FIFO, a directory) before opening it.
fn read_urdf(path: &Path) -> Result<String, ModelError> {
    use std::io::Read;
    let err = |message: String| ModelError::ReadFile {
        path: path.display().to_string(),
        message,
    };
    let meta = std::fs::metadata(path).map_err(|e| err(e.to_string()))?;
    if !meta.is_file() {
        return Err(err("not a regular file".into()));
    }
    if meta.len() > MAX_URDF_BYTES {
        return Err(err(format!(
            "{} bytes, more than the {MAX_URDF_BYTES} bytes a URDF may have",
            meta.len()
        )));
    }
    let file = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
    let mut text = String::new();
    file.take(MAX_URDF_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| err(e.to_string()))?;
    if text.len() as u64 > MAX_URDF_BYTES {
        return Err(err(format!(
            "more than the {MAX_URDF_BYTES} bytes a URDF may have"
        )));
    }
    Ok(text)
}

fn find(b: &[u8], from: usize, pat: &[u8]) -> Option<usize> {
    b.get(from..)?
        .windows(pat.len())
        .position(|w| w == pat)
        .map(|p| from + p)
}

/// Checks the element nesting depth of XML text against [`MAX_XML_DEPTH`] in one linear,
/// non-recursive pass (comments, CDATA, processing instructions, declarations and quoted
/// attribute values are skipped). Malformed XML is left to the parser.
pub fn check_xml_depth(xml: &str, path: &str) -> Result<(), ModelError> {
    let b = xml.as_bytes();
    let (mut i, mut depth, mut line) = (0usize, 0usize, 1usize);
    let lines = |from: usize, to: usize| {
        b[from..to.min(b.len())]
            .iter()
            .filter(|&&c| c == b'\n')
            .count()
    };
    while i < b.len() {
        if b[i] != b'<' {
            if b[i] == b'\n' {
                line += 1;
            }
            i += 1;
            continue;
        }
        let rest = &b[i..];
        let end = if rest.starts_with(b"<!--") {
            find(b, i + 4, b"-->").map(|e| e + 3)
        } else if rest.starts_with(b"<![CDATA[") {
            find(b, i + 9, b"]]>").map(|e| e + 3)
        } else if rest.starts_with(b"<?") {
            find(b, i + 2, b"?>").map(|e| e + 2)
        } else if rest.starts_with(b"<!") {
            // A declaration, possibly with an internal subset in brackets.
            let mut k = i + 2;
            let mut brackets = 0usize;
            loop {
                match b.get(k) {
                    None => break None,
                    Some(b'[') => brackets += 1,
                    Some(b']') => brackets = brackets.saturating_sub(1),
                    Some(b'>') if brackets == 0 => break Some(k + 1),
                    _ => {}
                }
                k += 1;
            }
        } else if rest.starts_with(b"</") {
            depth = depth.saturating_sub(1);
            find(b, i + 2, b">").map(|e| e + 1)
        } else {
            // A start tag: to its '>' outside quotes; `/>` closes it at once.
            let mut k = i + 1;
            let mut quote = None;
            loop {
                match (b.get(k), quote) {
                    (None, _) => break None,
                    (Some(&q), Some(open)) if q == open => quote = None,
                    (Some(_), Some(_)) => {}
                    (Some(&q), None) if q == b'"' || q == b'\'' => quote = Some(q),
                    (Some(b'>'), None) => break Some(k + 1),
                    _ => {}
                }
                k += 1;
            }
            .inspect(|&e| {
                if b[e - 2] != b'/' {
                    depth += 1;
                }
            })
        };
        if depth > MAX_XML_DEPTH {
            return Err(ModelError::XmlTooDeep {
                path: path.to_owned(),
                depth,
                limit: MAX_XML_DEPTH,
                line,
            });
        }
        let Some(end) = end else { break };
        line += lines(i, end);
        i = end;
    }
    Ok(())
}

fn finite3(v: &[f64; 3], element: impl FnOnce() -> String) -> Result<(), ModelError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ModelError::NonFinite { element: element() })
    }
}

fn joint_type_name(t: &JointType) -> &'static str {
    match t {
        JointType::Revolute => "revolute",
        JointType::Continuous => "continuous",
        JointType::Prismatic => "prismatic",
        JointType::Fixed => "fixed",
        JointType::Floating => "floating",
        JointType::Planar => "planar",
        JointType::Spherical => "spherical",
    }
}

/// The link's own inertial as a spatial inertia in the link frame, validated. `Ok(None)` when
/// the link has no (or an all-zero) inertial, which urdf-rs cannot tell apart.
fn link_inertia(link: &urdf_rs::Link) -> Result<Option<SpatialInertia>, ModelError> {
    let inl = &link.inertial;
    let t = &inl.inertia;
    let vals = [inl.mass.value, t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz];
    if vals.iter().any(|v| !v.is_finite()) {
        return Err(ModelError::NonFinite {
            element: format!("inertial of link {}", link.name),
        });
    }
    finite3(&inl.origin.xyz, || {
        format!("inertial origin of link {}", link.name)
    })?;
    finite3(&inl.origin.rpy, || {
        format!("inertial origin of link {}", link.name)
    })?;
    if vals.iter().all(|v| *v == 0.0) {
        return Ok(None);
    }
    let mass = inl.mass.value;
    if mass <= 0.0 {
        return Err(ModelError::NonPositiveMass {
            link: link.name.clone(),
            mass,
        });
    }
    let i = Matrix3::new(
        t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz,
    );
    let eig = SymmetricEigen::new(i).eigenvalues;
    let mut moments = [eig[0], eig[1], eig[2]];
    moments.sort_by(f64::total_cmp);
    let scale = moments[2].abs().max(f64::MIN_POSITIVE);
    if moments[0] <= INERTIA_RTOL * scale {
        return Err(ModelError::InertiaNotPositiveDefinite {
            link: link.name.clone(),
            moments,
        });
    }
    if moments[0] + moments[1] < moments[2] * (1.0 - INERTIA_RTOL) {
        return Err(ModelError::InertiaTriangleInequality {
            link: link.name.clone(),
            moments,
        });
    }
    let r = rpy_matrix(&inl.origin.rpy);
    let c = Vector3::from(inl.origin.xyz.0);
    Ok(Some(SpatialInertia::from_com(
        mass,
        &c,
        &(r * i * r.transpose()),
    )))
}

impl<const N: usize> Model<N> {
    /// Parses URDF text. Parse errors report the path as `<string>`.
    pub fn from_urdf_str(xml: &str) -> Result<Self, ModelError> {
        check_xml_depth(xml, "<string>")?;
        let robot = urdf_rs::read_from_string(xml).map_err(|e| ModelError::UrdfParse {
            path: "<string>".into(),
            message: e.to_string(),
        })?;
        Self::from_robot(&robot)
    }

    /// Reads and parses a URDF file; errors name the path.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let xml = read_urdf(path)?;
        check_xml_depth(&xml, &path.display().to_string())?;
        let robot = urdf_rs::read_from_string(&xml).map_err(|e| ModelError::UrdfParse {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_robot(&robot)
    }

    /// Builds the model from an already parsed (and possibly edited) URDF robot.
    ///
    /// Validates the tree (one root, one parent per link, no loops, known links), the joint
    /// types (revolute or fixed), revolute limits and axes, the inertials, and that there are
    /// exactly `N` revolute joints. Fixed-joint children are merged into their parent body; their
    /// frames stay available through [`Model::frame`].
    pub fn from_robot(robot: &urdf_rs::Robot) -> Result<Self, ModelError> {
        // Links by name.
        let mut link_index: HashMap<&str, usize> = HashMap::with_capacity(robot.links.len());
        for (i, l) in robot.links.iter().enumerate() {
            if link_index.insert(l.name.as_str(), i).is_some() {
                return Err(ModelError::DuplicateLink {
                    link: l.name.clone(),
                });
            }
        }
        // Joints: names, types, endpoints, parents.
        let mut joint_names_seen: HashMap<&str, usize> = HashMap::new();
        let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
        let mut child_joints: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
        let mut joint_child = Vec::with_capacity(robot.joints.len());
        for (ji, j) in robot.joints.iter().enumerate() {
            if joint_names_seen.insert(j.name.as_str(), ji).is_some() {
                return Err(ModelError::DuplicateJoint {
                    joint: j.name.clone(),
                });
            }
            match j.joint_type {
                JointType::Revolute | JointType::Fixed => {}
                ref other => {
                    return Err(ModelError::UnsupportedJointType {
                        joint: j.name.clone(),
                        joint_type: joint_type_name(other).into(),
                    });
                }
            }
            if j.mimic.is_some() {
                return Err(ModelError::MimicJoint {
                    joint: j.name.clone(),
                });
            }
            let lookup = |role: &'static str, name: &str| {
                link_index
                    .get(name)
                    .copied()
                    .ok_or_else(|| ModelError::UnknownLink {
                        joint: j.name.clone(),
                        role,
                        link: name.to_string(),
                    })
            };
            let p = lookup("parent", &j.parent.link)?;
            let c = lookup("child", &j.child.link)?;
            if let Some(prev) = parent_joint[c] {
                return Err(ModelError::MultipleParents {
                    link: j.child.link.clone(),
                    first_joint: robot.joints[prev].name.clone(),
                    second_joint: j.name.clone(),
                });
            }
            parent_joint[c] = Some(ji);
            child_joints[p].push(ji);
            joint_child.push(c);
        }
        let roots: Vec<usize> = (0..robot.links.len())
            .filter(|&l| parent_joint[l].is_none())
            .collect();
        if roots.len() != 1 {
            if roots.is_empty() && !robot.links.is_empty() {
                return Err(ModelError::KinematicLoop {
                    link: robot.links[0].name.clone(),
                });
            }
            return Err(ModelError::RootCount {
                roots: roots.iter().map(|&l| robot.links[l].name.clone()).collect(),
            });
        }
        let root = roots[0];

        // Depth-first traversal from the root, children in declaration order. Each stack entry
        // is a joint to cross; bodies are numbered in the order revolute joints are crossed.
        let mut frames: Vec<Frame> = Vec::with_capacity(robot.links.len());
        let mut link_frame: Vec<Option<usize>> = vec![None; robot.links.len()];
        let mut body_parent: Vec<Option<usize>> = Vec::new();
        let mut body_link: Vec<usize> = Vec::new();
        let mut tree_rot = Vec::new();
        let mut tree_pos = Vec::new();
        let mut axes = Vec::new();
        let mut names = Vec::new();
        let (mut lower, mut upper, mut velocity, mut effort) = (vec![], vec![], vec![], vec![]);
        frames.push(Frame {
            name: robot.links[root].name.clone(),
            body: None,
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
            tool: SpatialInertia::ZERO,
        });
        link_frame[root] = Some(0);
        let mut link_depth: Vec<usize> = vec![0; robot.links.len()];
        let mut stack: Vec<usize> = child_joints[root].iter().rev().copied().collect();
        while let Some(ji) = stack.pop() {
            let j = &robot.joints[ji];
            let c = joint_child[ji];
            if link_frame[c].is_some() {
                return Err(ModelError::KinematicLoop {
                    link: j.child.link.clone(),
                });
            }
            // Parent link is already placed (it was visited before its joints were pushed).
            let pf = link_index[j.parent.link.as_str()];
            let Some(parent_frame) = link_frame[pf] else {
                return Err(ModelError::KinematicLoop {
                    link: j.parent.link.clone(),
                });
            };
            link_depth[c] = link_depth[pf] + 1;
            if link_depth[c] > MAX_TREE_DEPTH {
                return Err(ModelError::TreeTooDeep {
                    link: j.child.link.clone(),
                    depth: link_depth[c],
                    limit: MAX_TREE_DEPTH,
                });
            }
            finite3(&j.origin.xyz, || format!("origin of joint {}", j.name))?;
            finite3(&j.origin.rpy, || format!("origin of joint {}", j.name))?;
            let pfr = &frames[parent_frame];
            let (body, prot, ppos) = (pfr.body, pfr.rot, pfr.pos);
            let jrot = prot * rpy_matrix(&j.origin.rpy);
            let jpos = ppos + prot * Vector3::from(j.origin.xyz.0);
            let frame = match j.joint_type {
                JointType::Fixed => Frame {
                    name: j.child.link.clone(),
                    body,
                    rot: jrot,
                    pos: jpos,
                    tool: SpatialInertia::ZERO,
                },
                _ => {
                    let axis = Vector3::from(j.axis.xyz.0);
                    let n = axis.norm();
                    if !n.is_finite() || n < 1e-12 {
                        return Err(ModelError::InvalidAxis {
                            joint: j.name.clone(),
                            axis: j.axis.xyz.0,
                        });
                    }
                    let l = &j.limit;
                    let vals = [l.lower, l.upper, l.velocity, l.effort];
                    if *l == urdf_rs::JointLimit::default() || vals.iter().any(|v| !v.is_finite()) {
                        return Err(ModelError::MissingLimits {
                            joint: j.name.clone(),
                        });
                    }
                    if l.lower >= l.upper || l.velocity <= 0.0 || l.effort <= 0.0 {
                        return Err(ModelError::InvalidLimits {
                            joint: j.name.clone(),
                            lower: l.lower,
                            upper: l.upper,
                            velocity: l.velocity,
                            effort: l.effort,
                        });
                    }
                    let b = body_parent.len();
                    body_parent.push(body);
                    body_link.push(c);
                    tree_rot.push(jrot);
                    tree_pos.push(jpos);
                    axes.push(axis / n);
                    names.push(j.name.clone());
                    lower.push(l.lower);
                    upper.push(l.upper);
                    velocity.push(l.velocity);
                    effort.push(l.effort);
                    Frame {
                        name: j.child.link.clone(),
                        body: Some(b),
                        rot: Matrix3::identity(),
                        pos: Vector3::zeros(),
                        tool: SpatialInertia::ZERO,
                    }
                }
            };
            link_frame[c] = Some(frames.len());
            frames.push(frame);
            stack.extend(child_joints[c].iter().rev().copied());
        }
        if let Some(l) = (0..robot.links.len()).find(|&l| link_frame[l].is_none()) {
            return Err(ModelError::KinematicLoop {
                link: robot.links[l].name.clone(),
            });
        }
        if names.len() != N {
            return Err(ModelError::JointCount {
                expected: N,
                found: names.len(),
                joints: names,
            });
        }

        // Inertias: each link's own inertial, validated, moved into its body frame and merged.
        let mut own: Vec<Option<SpatialInertia>> = Vec::with_capacity(robot.links.len());
        for link in &robot.links {
            own.push(link_inertia(link)?);
        }
        let mut body_si = vec![SpatialInertia::ZERO; N];
        for (l, si) in own.iter().enumerate() {
            let (Some(si), Some(f)) = (si, link_frame[l]) else {
                continue;
            };
            let fr = &frames[f];
            if let Some(b) = fr.body {
                body_si[b].add(&si.transformed(&fr.rot, &fr.pos));
            }
        }
        for (b, &l) in body_link.iter().enumerate() {
            if own[l].is_none() {
                return Err(ModelError::MissingInertial {
                    link: robot.links[l].name.clone(),
                });
            }
            debug_assert!(body_si[b].m > 0.0);
        }
        // Tool-side inertia of every frame: its link and all links fixed below it, in its frame.
        for (l, lf) in link_frame.iter().enumerate() {
            let Some(f) = *lf else { continue };
            let mut acc = SpatialInertia::ZERO;
            // (link, rotation, position) relative to link l
            let mut todo = vec![(l, Matrix3::identity(), Vector3::zeros())];
            while let Some((k, r, p)) = todo.pop() {
                if let Some(si) = &own[k] {
                    acc.add(&si.transformed(&r, &p));
                }
                for &ji in &child_joints[k] {
                    let j = &robot.joints[ji];
                    if j.joint_type == JointType::Fixed {
                        let jr = r * rpy_matrix(&j.origin.rpy);
                        let jp = p + r * Vector3::from(j.origin.xyz.0);
                        todo.push((joint_child[ji], jr, jp));
                    }
                }
            }
            frames[f].tool = acc;
        }

        let to_arr = |v: Vec<f64>| SVector::<f64, N>::from_iterator(v);
        let mut body_mass = [0.0; N];
        let mut body_com = [Vector3::zeros(); N];
        let mut body_inertia = [Matrix3::zeros(); N];
        for b in 0..N {
            let (m, c, i) = body_si[b].to_com();
            body_mass[b] = m;
            body_com[b] = c;
            body_inertia[b] = i;
        }
        let mut parent = [None; N];
        parent.copy_from_slice(&body_parent);
        let mut tr = [Matrix3::zeros(); N];
        tr.copy_from_slice(&tree_rot);
        let mut tp = [Vector3::zeros(); N];
        tp.copy_from_slice(&tree_pos);
        let mut ax = [Vector3::zeros(); N];
        ax.copy_from_slice(&axes);
        let frame_index = frames
            .iter()
            .enumerate()
            .map(|(i, f)| (f.name.clone(), i))
            .collect();
        Ok(Self {
            joint_names: names,
            parent,
            tree_rot: tr,
            tree_pos: tp,
            axis: ax,
            body_mass,
            body_com,
            body_inertia,
            limits: JointLimits {
                lower: to_arr(lower),
                upper: to_arr(upper),
                velocity: to_arr(velocity),
                effort: to_arr(effort),
            },
            frames,
            frame_index,
            gravity: Vector3::new(0.0, 0.0, -9.81),
            id: NEXT_MODEL_ID.fetch_add(1, Ordering::Relaxed),
        })
    }

    /// Joint names, length `N`, in joint order.
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// Index of the joint called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joint_names.iter().position(|n| n == name)
    }

    /// Position, velocity and effort limits from the URDF.
    pub fn limits(&self) -> &JointLimits<N> {
        &self.limits
    }

    /// The frame of a link (any link, including those attached by fixed joints).
    pub fn frame(&self, link_name: &str) -> Result<FrameId, ModelError> {
        self.frame_index
            .get(link_name)
            .map(|&i| FrameId(i))
            .ok_or_else(|| ModelError::UnknownFrame {
                link: link_name.to_string(),
            })
    }

    /// Name of the link a frame belongs to.
    pub fn frame_name(&self, frame: FrameId) -> &str {
        &self.frames[frame.0].name
    }

    /// Names of all frames (links), root first, in depth-first order.
    pub fn frame_names(&self) -> impl Iterator<Item = &str> {
        self.frames.iter().map(|f| f.name.as_str())
    }

    /// Gravity acceleration in the base frame, m/s² (default (0, 0, −9.81)).
    pub fn gravity(&self) -> Vector3<f64> {
        self.gravity
    }

    /// Sets the gravity acceleration in the base frame, m/s².
    pub fn set_gravity(&mut self, g: Vector3<f64>) {
        self.gravity = g;
    }

    /// Which joints move a frame: `mask[i]` is true when joint `i` is between the base and the
    /// frame. For `left_pad` of the dual arm: indices 0..7 true, 7..14 false.
    pub fn joint_mask(&self, frame: FrameId) -> [bool; N] {
        let mut mask = [false; N];
        let mut b = self.frames[frame.0].body;
        while let Some(i) = b {
            mask[i] = true;
            b = self.parent[i];
        }
        mask
    }

    /// Mass (kg), centre of mass (m, in the frame) and inertia about that centre of mass
    /// (kg·m², in the frame's axes) of the frame's link together with everything attached below
    /// it by fixed joints, i.e. the tool side of a sensor frame: for `left_ft_sensor` (a massless
    /// link) it is the pad. Used for the F/T sensor's gravity compensation. Zero mass gives a
    /// zero centre of mass.
    pub fn tool_inertial(&self, frame: FrameId) -> (f64, Vector3<f64>, Matrix3<f64>) {
        self.frames[frame.0].tool.to_com()
    }

    /// Mass (kg), centre of mass and inertia about it (body frame = child link frame of the
    /// joint) of moving body `joint` with its fixed children merged. `None` if `joint >= N`.
    pub fn body_inertial(&self, joint: usize) -> Option<(f64, Vector3<f64>, Matrix3<f64>)> {
        (joint < N).then(|| {
            (
                self.body_mass[joint],
                self.body_com[joint],
                self.body_inertia[joint],
            )
        })
    }

    /// Parent joint of joint `i` in the tree (`None` for joints on the base, or `i >= N`).
    pub fn parent_joint(&self, i: usize) -> Option<usize> {
        self.parent.get(i).copied().flatten()
    }
}

/// Checks specific to `config/robot/dual_arm.urdf` (see `docs/CONVENTIONS.md`).
impl Model<14> {
    /// [`Model::from_urdf_file`] plus [`Model::check_dual_arm`].
    pub fn dual_arm_from_urdf_file(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let m = Self::from_urdf_file(path)?;
        m.check_dual_arm()?;
        Ok(m)
    }

    /// [`Model::from_urdf_str`] plus [`Model::check_dual_arm`].
    pub fn dual_arm_from_urdf_str(xml: &str) -> Result<Self, ModelError> {
        let m = Self::from_urdf_str(xml)?;
        m.check_dual_arm()?;
        Ok(m)
    }

    /// [`Model::from_robot`] plus [`Model::check_dual_arm`] (for the emulator's edited robot).
    pub fn dual_arm_from_robot(robot: &urdf_rs::Robot) -> Result<Self, ModelError> {
        let m = Self::from_robot(robot)?;
        m.check_dual_arm()?;
        Ok(m)
    }

    /// Checks that the model is two serial arms of 7 revolute joints on the base, named and
    /// ordered `left_j1..left_j7, right_j1..right_j7`, each carrying `<arm>_ft_sensor` and
    /// `<arm>_pad` on its last body.
    pub fn check_dual_arm(&self) -> Result<(), ModelError> {
        for (arm, off) in [("left", 0usize), ("right", 7usize)] {
            for k in 0..7 {
                let i = off + k;
                let expected = format!("{arm}_j{}", k + 1);
                if self.joint_names[i] != expected {
                    return Err(ModelError::ArmStructure {
                        arm,
                        reason: format!(
                            "expected revolute joint `{expected}` at index {i}, found `{}`",
                            self.joint_names[i]
                        ),
                    });
                }
                let want_parent = if k == 0 { None } else { Some(i - 1) };
                if self.parent[i] != want_parent {
                    let got = self.parent[i].map_or("the base".to_string(), |p| {
                        format!("joint `{}`", self.joint_names[p])
                    });
                    let want = want_parent.map_or("the base".to_string(), |p| {
                        format!("joint `{}`", self.joint_names[p])
                    });
                    return Err(ModelError::ArmStructure {
                        arm,
                        reason: format!(
                            "joint `{expected}` is moved by {got}, expected a serial chain moved by {want}"
                        ),
                    });
                }
            }
            for suffix in ["ft_sensor", "pad"] {
                let name = format!("{arm}_{suffix}");
                let ok = self
                    .frame_index
                    .get(&name)
                    .is_some_and(|&f| self.frames[f].body == Some(off + 6));
                if !ok {
                    return Err(ModelError::ArmStructure {
                        arm,
                        reason: format!(
                            "frame `{name}` missing or not rigidly attached to the link of `{arm}_j7`"
                        ),
                    });
                }
            }
        }
        Ok(())
    }
}
