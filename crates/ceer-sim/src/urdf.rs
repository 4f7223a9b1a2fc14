//! URDF → [`Model`]: parent-before-child ordering, fixed joints merged into their moving parent (the
//! link kept as a named frame), validation with errors that name the offending link or joint.

use std::collections::HashMap;
use std::path::Path;

use crate::model::{
    BaseKind, Body, BodyInertia, Frame, Geom, Joint, JointKind, Model, Params, Pose, Shape,
};

/// Errors from reading a robot description.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read.
    #[error("cannot read {path}: {cause}")]
    Io {
        /// File path.
        path: String,
        /// Cause.
        cause: std::io::Error,
    },
    /// The XML is not a valid URDF.
    #[error("invalid URDF: {0}")]
    Parse(String),
    /// A joint type this simulator does not support.
    #[error(
        "joint '{joint}' has unsupported type '{kind}' (supported: revolute, continuous, prismatic, fixed)"
    )]
    UnknownJointType {
        /// Joint name.
        joint: String,
        /// The type attribute.
        kind: String,
    },
    /// A joint names a link that does not exist.
    #[error("joint '{joint}' refers to missing {role} link '{link}'")]
    MissingLink {
        /// Joint name.
        joint: String,
        /// "parent" or "child".
        role: &'static str,
        /// The missing link.
        link: String,
    },
    /// A link is the child of more than one joint.
    #[error("link '{link}' is the child of several joints ('{first}' and '{second}')")]
    SeveralParents {
        /// Link name.
        link: String,
        /// First joint.
        first: String,
        /// Second joint.
        second: String,
    },
    /// No root, or several roots.
    #[error(
        "the URDF must have exactly one root link (a link that is no joint's child); found {0:?}"
    )]
    Roots(Vec<String>),
    /// The joint graph has a cycle.
    #[error("the joints form a cycle through link '{0}'")]
    Cycle(String),
    /// Negative mass.
    #[error("link '{link}' has negative mass {mass} kg")]
    NegativeMass {
        /// Link name.
        link: String,
        /// Its mass.
        mass: f64,
    },
    /// An inertia tensor that is not positive definite.
    #[error(
        "link '{link}' has an inertia tensor that is not positive definite: {inertia:?} (ixx, iyy, izz, ixy, ixz, iyz)"
    )]
    InertiaNotPositiveDefinite {
        /// Link name.
        link: String,
        /// The tensor.
        inertia: [f64; 6],
    },
    /// A zero-length joint axis.
    #[error("joint '{0}' has a zero-length axis")]
    ZeroAxis(String),
    /// A moving body with no mass and no armature makes the mass matrix singular.
    #[error(
        "joint '{joint}' moves link '{link}' that has no mass, no inertia and no armature (singular dynamics)"
    )]
    MasslessBody {
        /// Joint name.
        joint: String,
        /// Link name.
        link: String,
    },
    /// The armature side file is malformed or names an unknown joint.
    #[error("actuator file: {0}")]
    Actuators(String),
}

/// Options for building a model.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Floating (default) or fixed base.
    pub base: BaseKind,
    /// Armature per joint name (kg·m²), e.g. from an actuators TOML side file.
    pub armature: HashMap<String, f64>,
}

/// Reads a URDF file.
pub fn load_urdf_file(path: &Path, opts: &LoadOptions) -> Result<Model, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
        path: path.display().to_string(),
        cause: source,
    })?;
    load_urdf_str(&text, opts)
}

/// Parses an actuators side file (`[armature] joint = value`).
pub fn parse_armature_toml(text: &str) -> Result<HashMap<String, f64>, ModelError> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        armature: HashMap<String, f64>,
    }
    let f: File = toml::from_str(text).map_err(|e| ModelError::Actuators(e.to_string()))?;
    for (name, a) in &f.armature {
        if !(a.is_finite() && *a >= 0.0) {
            return Err(ModelError::Actuators(format!(
                "joint '{name}': armature {a} must be ≥ 0"
            )));
        }
    }
    Ok(f.armature)
}

/// Parses URDF text into a model.
pub fn load_urdf_str(text: &str, opts: &LoadOptions) -> Result<Model, ModelError> {
    check_joint_types(text)?;
    let robot = urdf_rs::read_from_string(text).map_err(|e| ModelError::Parse(e.to_string()))?;
    build_model(&robot, opts)
}

/// urdf-rs rejects unknown joint types without naming the joint; scan the tags first.
fn check_joint_types(text: &str) -> Result<(), ModelError> {
    const KNOWN: [&str; 4] = ["revolute", "continuous", "prismatic", "fixed"];
    for tag in text.split("<joint").skip(1) {
        let Some(end) = tag.find('>') else { continue };
        let head = &tag[..end];
        if !head.starts_with(char::is_whitespace) {
            continue;
        }
        let attr = |key: &str| {
            let pat = format!("{key}=\"");
            head.find(&pat).map(|s| {
                let rest = &head[s + pat.len()..];
                rest[..rest.find('"').unwrap_or(rest.len())].to_string()
            })
        };
        if let Some(kind) = attr("type")
            && !KNOWN.contains(&kind.as_str())
        {
            let joint = attr("name").unwrap_or_else(|| "<unnamed>".into());
            return Err(ModelError::UnknownJointType { joint, kind });
        }
    }
    Ok(())
}

fn urdf_pose(p: &urdf_rs::Pose) -> Pose {
    Pose::from_xyz_rpy(p.xyz.0, p.rpy.0)
}

fn link_inertia(link: &urdf_rs::Link) -> Result<BodyInertia, ModelError> {
    let m = link.inertial.mass.value;
    let i = &link.inertial.inertia;
    let tensor = [i.ixx, i.iyy, i.izz, i.ixy, i.ixz, i.iyz];
    if m < 0.0 || !m.is_finite() {
        return Err(ModelError::NegativeMass {
            link: link.name.clone(),
            mass: m,
        });
    }
    // Marker links (Unitree's LL_FOOT: 1e-9 kg) may be point masses with a zero tensor; anything
    // heavier must have a positive-definite inertia.
    let point_mass_ok = m <= POINT_MASS_KG && tensor.iter().all(|v| *v == 0.0);
    if !point_mass_ok && !positive_definite(tensor) {
        return Err(ModelError::InertiaNotPositiveDefinite {
            link: link.name.clone(),
            inertia: tensor,
        });
    }
    let origin = urdf_pose(&link.inertial.origin);
    let local = BodyInertia {
        mass: m,
        com: [0.0; 3],
        inertia: tensor,
    };
    Ok(local.transformed(&origin))
}

/// Links up to this mass may carry a zero inertia tensor (markers, frames).
const POINT_MASS_KG: f64 = 1e-6;

/// Sylvester's criterion on (xx, yy, zz, xy, xz, yz).
fn positive_definite(t: [f64; 6]) -> bool {
    let [xx, yy, zz, xy, xz, yz] = t;
    let m2 = xx * yy - xy * xy;
    let det = xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz);
    t.iter().all(|v| v.is_finite()) && xx > 0.0 && m2 > 0.0 && det > 0.0
}

fn unit_axis(joint: &urdf_rs::Joint) -> Result<[f64; 3], ModelError> {
    let a = joint.axis.xyz.0;
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if n.is_nan() || n < 1e-9 {
        return Err(ModelError::ZeroAxis(joint.name.clone()));
    }
    Ok(a.map(|x| x / n))
}

/// How a link being visited attaches to the reduced tree.
enum Attach {
    Root,
    Fixed {
        body: usize,
        pose: Pose,
    },
    Joint {
        parent: usize,
        joint: usize,
        origin: Pose,
    },
}

/// The link tree: for each link, its parent joint (index into `robot.joints`).
struct Tree<'a> {
    link_index: HashMap<&'a str, usize>,
    /// Parent joint of each link (kept for diagnostics).
    #[allow(dead_code)]
    parent_joint: Vec<Option<usize>>,
    children: Vec<Vec<usize>>,
    root: usize,
}

fn build_tree(robot: &urdf_rs::Robot) -> Result<Tree<'_>, ModelError> {
    let link_index: HashMap<&str, usize> = robot
        .links
        .iter()
        .enumerate()
        .map(|(i, l)| (l.name.as_str(), i))
        .collect();
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut children = vec![Vec::new(); robot.links.len()];
    for (ji, j) in robot.joints.iter().enumerate() {
        let find = |name: &str, role| {
            link_index
                .get(name)
                .copied()
                .ok_or_else(|| ModelError::MissingLink {
                    joint: j.name.clone(),
                    role,
                    link: name.to_string(),
                })
        };
        let p = find(&j.parent.link, "parent")?;
        let c = find(&j.child.link, "child")?;
        if let Some(prev) = parent_joint[c] {
            return Err(ModelError::SeveralParents {
                link: j.child.link.clone(),
                first: robot.joints[prev].name.clone(),
                second: j.name.clone(),
            });
        }
        parent_joint[c] = Some(ji);
        children[p].push(ji);
    }
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&l| parent_joint[l].is_none())
        .collect();
    if roots.len() != 1 {
        // With every link having at most one parent, zero roots means a cycle.
        if roots.is_empty() {
            let name = robot
                .links
                .first()
                .map(|l| l.name.clone())
                .unwrap_or_default();
            return Err(ModelError::Cycle(name));
        }
        return Err(ModelError::Roots(
            roots.iter().map(|&l| robot.links[l].name.clone()).collect(),
        ));
    }
    let tree = Tree {
        link_index,
        parent_joint,
        children,
        root: roots[0],
    };
    // Links unreachable from the root sit on a cycle.
    let mut seen = vec![false; robot.links.len()];
    let mut stack = vec![tree.root];
    while let Some(l) = stack.pop() {
        seen[l] = true;
        for &j in &tree.children[l] {
            stack.push(tree.link_index[robot.joints[j].child.link.as_str()]);
        }
    }
    if let Some(l) = seen.iter().position(|s| !s) {
        return Err(ModelError::Cycle(robot.links[l].name.clone()));
    }
    Ok(tree)
}

fn build_model(robot: &urdf_rs::Robot, opts: &LoadOptions) -> Result<Model, ModelError> {
    let tree = build_tree(robot)?;
    for name in opts.armature.keys() {
        if !robot
            .joints
            .iter()
            .any(|j| &j.name == name && j.joint_type != urdf_rs::JointType::Fixed)
        {
            return Err(ModelError::Actuators(format!(
                "armature given for unknown joint '{name}'"
            )));
        }
    }
    let mut bodies = Vec::new();
    let mut joints = Vec::new();
    let mut frames = Vec::new();
    let mut geoms = Vec::new();
    let mut skipped = Vec::new();
    // Depth-first, children in joint-file order, bodies created when their link is visited: the
    // body order is parent-before-child and each chain's joints stay contiguous, which reproduces
    // the G1's standard joint order from its URDF.
    let mut stack = vec![(tree.root, Attach::Root)];
    while let Some((link, attach)) = stack.pop() {
        let l = &robot.links[link];
        let (body, pose_in_body) = match attach {
            Attach::Root => {
                bodies.push(Body {
                    name: l.name.clone(),
                    parent: None,
                    inertia: BodyInertia::ZERO,
                });
                (0, Pose::IDENTITY)
            }
            Attach::Fixed { body, pose } => (body, pose),
            Attach::Joint {
                parent,
                joint,
                origin,
            } => {
                joints.push(make_joint(&robot.joints[joint], origin, opts)?);
                bodies.push(Body {
                    name: l.name.clone(),
                    parent: Some(parent),
                    inertia: BodyInertia::ZERO,
                });
                (bodies.len() - 1, Pose::IDENTITY)
            }
        };
        let inertia = link_inertia(l)?.transformed(&pose_in_body);
        bodies[body].inertia = bodies[body].inertia.combined(&inertia);
        frames.push(Frame {
            name: l.name.clone(),
            body,
            pose: pose_in_body,
        });
        for c in &l.collision {
            let pose = pose_in_body.compose(&urdf_pose(&c.origin));
            match geom_shape(&c.geometry) {
                Some(shape) => geoms.push(Geom {
                    link: l.name.clone(),
                    body,
                    pose,
                    shape,
                }),
                None => skipped.push((
                    l.name.clone(),
                    "mesh collision geometry is not supported".into(),
                )),
            }
        }
        // Push children in reverse so they pop in file order.
        for &ji in tree.children[link].iter().rev() {
            let j = &robot.joints[ji];
            let child = tree.link_index[j.child.link.as_str()];
            let origin = pose_in_body.compose(&urdf_pose(&j.origin));
            let next = match j.joint_type {
                urdf_rs::JointType::Fixed => Attach::Fixed { body, pose: origin },
                _ => Attach::Joint {
                    parent: body,
                    joint: ji,
                    origin,
                },
            };
            stack.push((child, next));
        }
    }
    for (j, joint) in joints.iter().enumerate() {
        let b = &bodies[j + 1];
        let i = &b.inertia;
        if i.mass <= 0.0 && i.inertia.iter().all(|v| *v == 0.0) && joint.armature <= 0.0 {
            return Err(ModelError::MasslessBody {
                joint: joint.name.clone(),
                link: b.name.clone(),
            });
        }
    }
    let kinds = std::iter::once(JointKind::Revolute)
        .chain(joints.iter().map(|j| j.kind))
        .collect();
    let mut model = Model {
        name: robot.name.clone(),
        bodies,
        joints,
        kinds,
        axis_code: vec![],
        frames,
        geoms,
        skipped_geoms: skipped,
        base: opts.base,
        gravity: [0.0, 0.0, -9.81],
        dof_parent: vec![],
        m_row_start: vec![],
        m_row_len: vec![],
        m_col: vec![],
        p64: empty_params(),
        p32: empty_params(),
    };
    model.rebuild_params();
    Ok(model)
}

fn empty_params<E>() -> Params<E> {
    Params {
        tree_rot: vec![],
        tree_pos: vec![],
        axis: vec![],
        mass: vec![],
        h: vec![],
        rot_inertia: vec![],
        armature_dof: vec![],
    }
}

fn make_joint(j: &urdf_rs::Joint, origin: Pose, opts: &LoadOptions) -> Result<Joint, ModelError> {
    let (kind, continuous) = match j.joint_type {
        urdf_rs::JointType::Revolute => (JointKind::Revolute, false),
        urdf_rs::JointType::Continuous => (JointKind::Revolute, true),
        urdf_rs::JointType::Prismatic => (JointKind::Prismatic, false),
        ref other => {
            return Err(ModelError::UnknownJointType {
                joint: j.name.clone(),
                kind: format!("{other:?}").to_lowercase(),
            });
        }
    };
    let axis = unit_axis(j)?;
    let lim = &j.limit;
    let (lower, upper) = if continuous || (lim.lower == 0.0 && lim.upper == 0.0) {
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        (lim.lower, lim.upper)
    };
    let positive_or_inf = |v: f64| if v > 0.0 { v } else { f64::INFINITY };
    let dynamics = j.dynamics.as_ref();
    Ok(Joint {
        name: j.name.clone(),
        kind,
        continuous,
        origin,
        axis,
        lower,
        upper,
        effort: positive_or_inf(lim.effort),
        velocity: positive_or_inf(lim.velocity),
        armature: opts.armature.get(&j.name).copied().unwrap_or(0.0),
        damping: dynamics.map_or(0.0, |d| d.damping),
        friction: dynamics.map_or(0.0, |d| d.friction),
    })
}

fn geom_shape(g: &urdf_rs::Geometry) -> Option<Shape> {
    match g {
        urdf_rs::Geometry::Sphere { radius } => Some(Shape::Sphere { radius: *radius }),
        urdf_rs::Geometry::Capsule { radius, length } => Some(Shape::Capsule {
            radius: *radius,
            half_length: length / 2.0,
        }),
        // A cylinder becomes the capsule with the same radius and segment length.
        urdf_rs::Geometry::Cylinder { radius, length } => Some(Shape::Capsule {
            radius: *radius,
            half_length: length / 2.0,
        }),
        urdf_rs::Geometry::Box { size } => Some(Shape::Box {
            half_extents: size.0.map(|s| s / 2.0),
        }),
        urdf_rs::Geometry::Mesh { .. } => None,
    }
}
