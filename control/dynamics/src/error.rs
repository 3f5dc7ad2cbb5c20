//! The crate's error type: every way a URDF can be rejected, each naming the link or joint.

use thiserror::Error;

/// Why a URDF could not be turned into a [`crate::Model`]. Every variant names the offending
/// link, joint, frame or file.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ModelError {
    /// The URDF file could not be read.
    #[error("cannot read URDF file {path}: {message}")]
    ReadFile {
        /// Path as given by the caller.
        path: String,
        /// The I/O error.
        message: String,
    },
    /// The URDF text is not valid URDF XML (`path` is `<string>` for in-memory URDF).
    #[error("cannot parse URDF {path}: {message}")]
    UrdfParse {
        /// File path, or `<string>` when parsed from memory.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// Two `<link>` elements share a name.
    #[error("link `{link}` is defined more than once")]
    DuplicateLink {
        /// The repeated link name.
        link: String,
    },
    /// Two `<joint>` elements share a name.
    #[error("joint `{joint}` is defined more than once")]
    DuplicateJoint {
        /// The repeated joint name.
        joint: String,
    },
    /// A joint names a parent or child link that does not exist.
    #[error("joint `{joint}` refers to unknown {role} link `{link}`")]
    UnknownLink {
        /// The joint.
        joint: String,
        /// `parent` or `child`.
        role: &'static str,
        /// The missing link name.
        link: String,
    },
    /// A link is the child of more than one joint (the URDF is not a tree).
    #[error("link `{link}` has more than one parent joint: `{first_joint}` and `{second_joint}`")]
    MultipleParents {
        /// The link with two parents.
        link: String,
        /// First joint that has it as a child.
        first_joint: String,
        /// Second joint that has it as a child.
        second_joint: String,
    },
    /// Links that cannot be reached from the root: the joints form a cycle through `link`.
    #[error(
        "kinematic loop: link `{link}` is not reachable from the root (the joints form a cycle)"
    )]
    KinematicLoop {
        /// A link on or below the cycle.
        link: String,
    },
    /// The URDF has no link without a parent, or several of them.
    #[error("the URDF must have exactly one root link, found {roots:?}")]
    RootCount {
        /// All links without a parent joint.
        roots: Vec<String>,
    },
    /// Only revolute and fixed joints are supported.
    #[error(
        "joint `{joint}` has unsupported type {joint_type} (only revolute and fixed are supported)"
    )]
    UnsupportedJointType {
        /// The joint.
        joint: String,
        /// Its URDF type (`prismatic`, `continuous`, `floating`, `planar`, `spherical`).
        joint_type: String,
    },
    /// Mimic joints are not supported.
    #[error("joint `{joint}` is a mimic joint, which is not supported")]
    MimicJoint {
        /// The joint.
        joint: String,
    },
    /// A revolute joint without a `<limit>` element (or with unbounded values).
    #[error(
        "revolute joint `{joint}` has no (finite) limits: lower, upper, velocity and effort are required"
    )]
    MissingLimits {
        /// The joint.
        joint: String,
    },
    /// A revolute joint whose limits are inconsistent.
    #[error(
        "revolute joint `{joint}` has invalid limits: lower {lower}, upper {upper}, velocity {velocity}, \
         effort {effort} (need lower < upper, velocity > 0, effort > 0)"
    )]
    InvalidLimits {
        /// The joint.
        joint: String,
        /// Lower position limit, rad.
        lower: f64,
        /// Upper position limit, rad.
        upper: f64,
        /// Velocity limit, rad/s.
        velocity: f64,
        /// Effort limit, N·m.
        effort: f64,
    },
    /// A revolute joint with a zero or non-finite axis.
    #[error("joint `{joint}` has an invalid axis {axis:?} (must be finite and non-zero)")]
    InvalidAxis {
        /// The joint.
        joint: String,
        /// The axis as written.
        axis: [f64; 3],
    },
    /// A non-finite number in an origin or inertial element.
    #[error("non-finite value in {element}")]
    NonFinite {
        /// Which element, e.g. `origin of joint left_j1`.
        element: String,
    },
    /// A link moved by a revolute joint has no `<inertial>` (or an all-zero one).
    #[error(
        "link `{link}` is moved by a revolute joint but has no inertial (mass and inertia are required)"
    )]
    MissingInertial {
        /// The link.
        link: String,
    },
    /// A link's mass is zero or negative while its inertial is given.
    #[error("link `{link}` has non-physical mass {mass} kg (must be > 0)")]
    NonPositiveMass {
        /// The link.
        link: String,
        /// The mass as written.
        mass: f64,
    },
    /// A link's rotational inertia is not positive definite.
    #[error(
        "link `{link}` has an inertia tensor that is not positive definite (principal moments {moments:?})"
    )]
    InertiaNotPositiveDefinite {
        /// The link.
        link: String,
        /// Principal moments of inertia, kg·m².
        moments: [f64; 3],
    },
    /// A link's principal moments violate the triangle inequality I₁ + I₂ ≥ I₃.
    #[error(
        "link `{link}` has principal moments {moments:?} that violate the triangle inequality \
         (each must be at most the sum of the other two)"
    )]
    InertiaTriangleInequality {
        /// The link.
        link: String,
        /// Principal moments of inertia, kg·m².
        moments: [f64; 3],
    },
    /// The number of revolute joints differs from the model's `N`.
    #[error("the URDF has {found} revolute joints {joints:?}, the model expects {expected}")]
    JointCount {
        /// `N`.
        expected: usize,
        /// Revolute joints found.
        found: usize,
        /// Their names, in tree order.
        joints: Vec<String>,
    },
    /// The URDF is not the dual-arm robot of `docs/CONVENTIONS.md` (two serial 7-joint arms).
    #[error("dual-arm structure: {arm} arm: {reason}")]
    ArmStructure {
        /// `left` or `right`.
        arm: &'static str,
        /// What is wrong, naming the joint or frame.
        reason: String,
    },
    /// [`crate::Model::frame`] was asked for a link that does not exist.
    #[error("no link named `{link}` in the model")]
    UnknownFrame {
        /// The requested name.
        link: String,
    },
    /// The URDF nests elements deeper than [`crate::MAX_XML_DEPTH`] (checked by a
    /// non-recursive scan before the recursive XML parser runs, which would overflow the stack).
    #[error(
        "URDF {path}: elements nested {depth} deep at line {line}, more than the {limit} allowed"
    )]
    XmlTooDeep {
        /// File path, or `<string>`.
        path: String,
        /// The depth reached.
        depth: usize,
        /// The bound.
        limit: usize,
        /// The line of the element that went beyond it.
        line: usize,
    },
    /// The kinematic tree is deeper than [`crate::MAX_TREE_DEPTH`] links.
    #[error("link `{link}` is {depth} joints below the root, more than the {limit} allowed")]
    TreeTooDeep {
        /// The first link beyond the bound.
        link: String,
        /// Its depth.
        depth: usize,
        /// The bound.
        limit: usize,
    },
}
