//! The `foxglove.SceneUpdate` messages of a frame: the collision geometry on the body frames, the
//! external forces as arrows and the caller's command markers as spheres.

use ceer_sim::batch::Data;
use ceer_sim::model::{Model, Shape};
use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::WORLD_FRAME;
use super::messages::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, FoxPose, KeyValuePair, Quaternion,
    SceneEntity, SceneEntityDeletion, SceneUpdate, SpherePrimitive, Time, Vector3, round6,
};
use super::options::RecordOptions;
use crate::geometry::{mat3, norm, quat_from_arc, quat_from_mat};

/// A commanded target drawn as a sphere on `/scene/commands` (e.g. a hand target), in the world
/// frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandMarker {
    /// Label, written as the entity metadata key `name` (e.g. `left_hand_target`).
    pub name: String,
    /// Target position in the world frame (m).
    pub position: [f64; 3],
    /// Sphere diameter (m).
    pub diameter: f64,
    /// Colour (r, g, b, a), each in 0..1.
    pub color: [f64; 4],
}

impl CommandMarker {
    /// A 4 cm green marker at `position` (world frame).
    pub fn new(name: impl Into<String>, position: [f64; 3]) -> Self {
        Self {
            name: name.into(),
            position,
            diameter: 0.04,
            color: [0.1, 0.9, 0.2, 0.8],
        }
    }
}

/// A body's pose in the world: rotation (body → world, row-major) and origin (m).
pub(super) type BodyPose = ([[f64; 3]; 3], [f64; 3]);

/// The collision geometry as one entity per body (frame = the body's link), plus the ground.
pub(super) fn geometry_entities(model: &Model, o: &RecordOptions) -> Vec<SceneEntity> {
    let color = Color::from_array([0.75, 0.75, 0.8, 0.9]);
    let mut per_body: Vec<SceneEntity> = model
        .bodies
        .iter()
        .map(|b| SceneEntity::new(Time::ZERO, &b.name, &format!("geom/{}", b.name)))
        .collect();
    for g in &model.geoms {
        let e = &mut per_body[g.body];
        let pose = FoxPose {
            position: Vector3::from_array(g.pose.pos),
            orientation: Quaternion::from_wxyz(quat_from_mat(&g.pose.rot)),
        };
        match g.shape {
            Shape::Sphere { radius } => e.spheres.push(SpherePrimitive {
                pose,
                size: Vector3::from_array([2.0 * radius; 3]),
                color,
            }),
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let d = 2.0 * radius;
                e.cylinders.push(CylinderPrimitive {
                    pose,
                    size: Vector3::from_array([d, d, 2.0 * half_length]),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color,
                });
                for sign in [-1.0, 1.0] {
                    e.spheres.push(SpherePrimitive {
                        pose: FoxPose {
                            position: Vector3::from_array(g.pose.apply([
                                0.0,
                                0.0,
                                sign * half_length,
                            ])),
                            orientation: pose.orientation,
                        },
                        size: Vector3::from_array([d; 3]),
                        color,
                    });
                }
            }
            Shape::Box { half_extents } => e.cubes.push(CubePrimitive {
                pose,
                size: Vector3::from_array(half_extents.map(|h| 2.0 * h)),
                color,
            }),
        }
    }
    let mut entities: Vec<SceneEntity> = per_body
        .into_iter()
        .filter(|e| !(e.spheres.is_empty() && e.cylinders.is_empty() && e.cubes.is_empty()))
        .collect();
    if let Some(h) = o.ground_height {
        let thickness = 0.02;
        let mut ground = SceneEntity::new(Time::ZERO, WORLD_FRAME, "ground");
        ground.cubes.push(CubePrimitive {
            pose: FoxPose {
                position: Vector3::from_array([0.0, 0.0, h - 0.5 * thickness]),
                orientation: Quaternion::IDENTITY,
            },
            size: Vector3::from_array([
                2.0 * o.ground_half_size,
                2.0 * o.ground_half_size,
                thickness,
            ]),
            color: Color::from_array([0.35, 0.37, 0.4, 1.0]),
        });
        entities.push(ground);
    }
    entities
}

/// The `/scene/commands` message: a delete-all, then one world-frame entity with a sphere per
/// marker.
pub(super) fn command_markers(commands: &[CommandMarker], stamp: Time) -> SceneUpdate {
    let mut entities = Vec::new();
    if !commands.is_empty() {
        let mut e = SceneEntity::new(stamp, WORLD_FRAME, "commands");
        e.frame_locked = false;
        for (i, c) in commands.iter().enumerate() {
            e.spheres.push(SpherePrimitive {
                pose: FoxPose {
                    position: Vector3::from_array(c.position),
                    orientation: Quaternion::IDENTITY,
                },
                size: Vector3::from_array([c.diameter; 3]),
                color: Color::from_array(c.color),
            });
            e.metadata.push(KeyValuePair {
                key: format!("name{i}"),
                value: c.name.clone(),
            });
        }
        entities.push(e);
    }
    SceneUpdate {
        deletions: vec![delete_all(stamp)],
        entities,
    }
}

/// The `/scene/forces` message of environment `env`: a delete-all, then one world-frame entity
/// per body with an external force (an arrow from the application point along the force) or a
/// pure torque (an arrow from the body origin along the torque axis). `pose(b)` is body `b`'s
/// pose in the world.
pub(super) fn force_arrows(
    model: &Model,
    data: &Data,
    env: usize,
    stamp: Time,
    o: &RecordOptions,
    pose: impl Fn(usize) -> BodyPose,
) -> SceneUpdate {
    let mut entities = Vec::new();
    for (b, body) in model.bodies.iter().enumerate() {
        if !data.ext_used.get(b).copied().unwrap_or(false) {
            continue;
        }
        let [f, p, tq] = data.external_wrench(env, b).map(|v| v.map(f64::from));
        let (rot, pos) = pose(b);
        let mut e = SceneEntity::new(stamp, WORLD_FRAME, &format!("force/{}", body.name));
        e.frame_locked = false;
        let fm = norm(f);
        if fm > o.min_magnitude {
            let point = (DVec3::from(pos) + mat3(&rot) * DVec3::from(p)).to_array();
            e.arrows
                .push(arrow(point, f, fm * o.force_scale, [0.9, 0.1, 0.1, 1.0]));
            e.metadata.push(kv("force_n", fm));
        }
        let tm = norm(tq);
        if tm > o.min_magnitude {
            e.arrows
                .push(arrow(pos, tq, tm * o.torque_scale, [0.7, 0.1, 0.8, 1.0]));
            e.metadata.push(kv("torque_nm", tm));
        }
        if !e.arrows.is_empty() {
            entities.push(e);
        }
    }
    SceneUpdate {
        deletions: vec![delete_all(stamp)],
        entities,
    }
}

fn delete_all(stamp: Time) -> SceneEntityDeletion {
    SceneEntityDeletion {
        timestamp: stamp,
        kind: SceneEntityDeletion::ALL,
        id: String::new(),
    }
}

fn kv(key: &str, v: f64) -> KeyValuePair {
    KeyValuePair {
        key: key.to_string(),
        value: format!("{v:.3}"),
    }
}

/// An arrow from `tail` along `dir` of total length `length` (head 20 % of it, 1–5 cm).
fn arrow(tail: [f64; 3], dir: [f64; 3], length: f64, color: [f64; 4]) -> ArrowPrimitive {
    let head = (0.2 * length).clamp(0.01, 0.05).min(length);
    ArrowPrimitive {
        pose: FoxPose {
            position: Vector3::from_array(tail),
            orientation: Quaternion::from_wxyz(quat_x_to(dir)),
        },
        shaft_length: round6(length - head),
        shaft_diameter: 0.01,
        head_length: round6(head),
        head_diameter: 0.025,
        color: Color::from_array(color),
    }
}

/// The shortest rotation taking +x (an arrow's axis) onto `dir`, `(w, x, y, z)`; the identity
/// for a zero or non-finite `dir`.
fn quat_x_to(dir: [f64; 3]) -> [f64; 4] {
    let n = norm(dir);
    if n == 0.0 || !n.is_finite() {
        return [1.0, 0.0, 0.0, 0.0];
    }
    quat_from_arc([1.0, 0.0, 0.0], dir.map(|c| c / n))
}
