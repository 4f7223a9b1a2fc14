//! Recordings: write short G1 recordings to a temporary directory, read them back with the mcap
//! crate and check channels, schemas, message counts and content (body poses against the batched
//! kinematics, force arrows only while a force is on, geometry primitive counts, joint states).

#![allow(clippy::needless_range_loop)]

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

use ceer_env::record::{
    self, CommandMarker, FrameTransforms, GeometryMode, JointStates, RecordError, RecordOptions,
    Recorder, SceneUpdate,
};
use ceer_sim::batch::{self, Data, State};
use ceer_sim::model::{Model, Shape};
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, g1, scenario};
use serde_json::Value;

/// A fresh temporary directory for one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ceer-record-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// All messages of a file, per topic, as (log time, JSON).
fn read_messages(bytes: &[u8]) -> BTreeMap<String, Vec<(u64, Value)>> {
    let mut out: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).expect("mcap stream") {
        let m = m.expect("message");
        let v: Value = serde_json::from_slice(&m.data).expect("json message");
        out.entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, v));
    }
    out
}

/// A minimal jsonschema check: `type`, `required`, `properties`, `items`.
fn conforms(schema: &Value, v: &Value, at: &str) -> Result<(), String> {
    if let Some(t) = schema.get("type").and_then(Value::as_str) {
        let ok = match t {
            "object" => v.is_object(),
            "array" => v.is_array(),
            "number" => v.is_number(),
            "integer" => v.is_u64() || v.is_i64(),
            "string" => v.is_string(),
            "boolean" => v.is_boolean(),
            _ => true,
        };
        if !ok {
            return Err(format!("{at}: expected {t}, got {v}"));
        }
    }
    if let Some(req) = schema.get("required").and_then(Value::as_array) {
        for r in req {
            let r = r.as_str().unwrap();
            if v.get(r).is_none() {
                return Err(format!("{at}: missing required `{r}`"));
            }
        }
    }
    if let Some(props) = schema.get("properties").and_then(Value::as_object) {
        for (k, s) in props {
            if let Some(x) = v.get(k) {
                conforms(s, x, &format!("{at}.{k}"))?;
            }
        }
    }
    if let (Some(items), Some(arr)) = (schema.get("items"), v.as_array()) {
        for (i, x) in arr.iter().enumerate() {
            conforms(items, x, &format!("{at}[{i}]"))?;
        }
    }
    Ok(())
}

/// What the test knows about one recorded frame.
struct Expected {
    t_ns: u64,
    base_pos: [f64; 3],
    base_quat_wxyz: [f64; 4],
    q: Vec<f64>,
    /// Body positions in the world from `batch::kinematics` (f32), per body.
    body_pos: Vec<[f64; 3]>,
    /// (application point in the world, force) when the force on the recorded env is on.
    force: Option<([f64; 3], [f64; 3])>,
}

const N_ENVS: usize = 3;
const ENV: usize = 1;
const STEPS: usize = 40;
const EVERY: usize = 2;
const FORCE_ON: std::ops::Range<usize> = 10..30;

fn g1_model() -> Model {
    g1::load(BaseKind::Floating).expect("G1 loads")
}

/// Records `STEPS` physics steps of environment `ENV` of a standing batch, a 25 N push on the left
/// hand of `ENV` during `FORCE_ON` (and a constant push on env 0, which must not show).
fn record_batch(path: &std::path::Path, options: RecordOptions) -> (Model, Vec<Expected>) {
    let model = g1_model();
    let cfg = StepConfig::default();
    let mut state = State::new(&model, N_ENVS);
    let mut data = Data::new(&model, &state);
    scenario::setup_stand(&model, &mut state, &mut data);
    let hand = &model.frames[model.frame_index("left_hand_ee").unwrap()];
    let (hb, hp) = (hand.body, hand.pose.pos.map(|x| x as f32));
    let force = [0.0f32, 25.0, -10.0];
    data.set_external_force(0, hb, [40.0, 0.0, 0.0], hp);
    let marker = CommandMarker::new("left_hand_target", [0.3, 0.2, 0.9]);
    let mut rec = Recorder::create_with(path, &model, options).expect("create");
    let s = state.stride;
    let mut expected = Vec::new();
    for k in 0..=STEPS {
        let on = FORCE_ON.contains(&k);
        data.set_external_force(ENV, hb, if on { force } else { [0.0; 3] }, hp);
        let t = k as f64 * cfg.dt;
        let written = rec
            .record_step(t, &model, &state, &data, ENV, std::slice::from_ref(&marker))
            .expect("record");
        assert_eq!(written, k % EVERY == 0, "step {k}");
        if written {
            batch::kinematics(&model, &state, &mut data);
            let v = |buf: &[f32], c: usize| f64::from(buf[c * s + ENV]);
            let body_pos: Vec<[f64; 3]> = (0..model.n_bodies())
                .map(|b| std::array::from_fn(|c| v(&data.body_pos_world, b * 3 + c)))
                .collect();
            let point: [f64; 3] = std::array::from_fn(|i| {
                body_pos[hb][i]
                    + (0..3)
                        .map(|c| v(&data.body_rot_world, hb * 9 + i * 3 + c) * f64::from(hp[c]))
                        .sum::<f64>()
            });
            expected.push(Expected {
                t_ns: (t * 1e9).round() as u64,
                base_pos: std::array::from_fn(|c| v(&state.base_pos, c)),
                base_quat_wxyz: std::array::from_fn(|c| v(&state.base_quat, c)),
                q: (0..model.n_joints()).map(|j| v(&state.q, j)).collect(),
                body_pos,
                force: on.then(|| (point, force.map(f64::from))),
            });
        }
        if k < STEPS {
            batch::step(&model, &cfg, &mut state, &mut data);
        }
    }
    assert_eq!(rec.finish().expect("finish"), expected.len() as u64);
    (model, expected)
}

#[test]
fn channels_schemas_counts_and_content() {
    let dir = temp_dir("content");
    let path = dir.join("batch.mcap");
    let options = RecordOptions {
        every: EVERY,
        ..RecordOptions::default()
    };
    let (model, expected) = record_batch(&path, options);
    let bytes = std::fs::read(&path).unwrap();
    let n_frames = expected.len();
    assert_eq!(n_frames, STEPS / EVERY + 1);

    // Summary: channels, schemas, statistics.
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary written");
    let mut topics: HashMap<String, (String, String, String)> = HashMap::new();
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().expect("schema");
        let schema_json: Value = serde_json::from_slice(&schema.data).expect("schema is JSON");
        assert_eq!(schema_json["title"], schema.name.as_str());
        topics.insert(
            ch.topic.clone(),
            (
                schema.name.clone(),
                schema.encoding.clone(),
                ch.message_encoding.clone(),
            ),
        );
    }
    let want = [
        ("/tf", "foxglove.FrameTransforms"),
        ("/scene/geometry", "foxglove.SceneUpdate"),
        ("/scene/forces", "foxglove.SceneUpdate"),
        ("/scene/commands", "foxglove.SceneUpdate"),
        ("/joint_states", "foxglove.JointStates"),
        ("/joint_targets", "foxglove.JointStates"),
    ];
    assert_eq!(topics.len(), want.len());
    for (topic, schema) in want {
        let (name, enc, msg_enc) = &topics[topic];
        assert_eq!(
            (name.as_str(), enc.as_str(), msg_enc.as_str()),
            (schema, "jsonschema", "json"),
            "{topic}"
        );
    }
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, (want.len() * n_frames) as u64);

    // Every message conforms to its embedded schema; counts and timestamps per topic.
    let schemas: HashMap<String, Value> = summary
        .channels
        .values()
        .map(|ch| {
            let s = ch.schema.as_ref().unwrap();
            (ch.topic.clone(), serde_json::from_slice(&s.data).unwrap())
        })
        .collect();
    let msgs = read_messages(&bytes);
    for (topic, _) in want {
        let list = &msgs[topic];
        assert_eq!(list.len(), n_frames, "{topic}");
        for ((t, v), e) in list.iter().zip(&expected) {
            assert_eq!(*t, e.t_ns, "{topic}");
            conforms(&schemas[topic], v, topic).unwrap();
        }
    }

    // /tf: one transform per body, world → link, unit quaternions, poses = batched kinematics.
    for ((_, v), e) in msgs["/tf"].iter().zip(&expected) {
        let tf: FrameTransforms = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(tf.transforms.len(), model.n_bodies());
        for (b, (tr, body)) in tf.transforms.iter().zip(&model.bodies).enumerate() {
            assert_eq!(tr.parent_frame_id, "world");
            assert_eq!(tr.child_frame_id, body.name);
            let stamp = u64::from(tr.timestamp.sec) * 1_000_000_000 + u64::from(tr.timestamp.nsec);
            assert_eq!(stamp, e.t_ns);
            let q = [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w];
            assert!(q.iter().all(|c| c.is_finite()));
            let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            assert!((n - 1.0).abs() < 1e-5, "body {b}: |q| = {n}");
            let p = [tr.translation.x, tr.translation.y, tr.translation.z];
            for (c, (got, want)) in p.iter().zip(e.body_pos[b]).enumerate() {
                assert!((got - want).abs() < 1e-4, "body {b} axis {c}");
            }
        }
        let pelvis = &tf.transforms[0];
        assert_eq!(pelvis.child_frame_id, "pelvis");
        let p = [
            pelvis.translation.x,
            pelvis.translation.y,
            pelvis.translation.z,
        ];
        for (c, (got, want)) in p.iter().zip(e.base_pos).enumerate() {
            assert!((got - want).abs() < 2e-6, "pelvis axis {c}");
        }
        // Same rotation as the state's (w, x, y, z) quaternion, up to sign.
        let [w, x, y, z] = e.base_quat_wxyz;
        let r = &pelvis.rotation;
        let dot = (r.x * x + r.y * y + r.z * z + r.w * w).abs();
        assert!((dot - 1.0).abs() < 1e-5, "pelvis rotation dot {dot}");
    }

    // /scene/forces: an arrow at the application point along the force exactly while it is on.
    for ((_, v), e) in msgs["/scene/forces"].iter().zip(&expected) {
        let up: SceneUpdate = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(up.deletions.len(), 1, "delete-all first");
        assert_eq!(up.deletions[0].kind, 1);
        match e.force {
            None => assert!(up.entities.is_empty(), "no arrow without force"),
            Some((point, f)) => {
                assert_eq!(up.entities.len(), 1);
                let ent = &up.entities[0];
                assert_eq!(ent.frame_id, "world");
                assert_eq!(ent.arrows.len(), 1);
                let a = &ent.arrows[0];
                let tail = [a.pose.position.x, a.pose.position.y, a.pose.position.z];
                for c in 0..3 {
                    assert!((tail[c] - point[c]).abs() < 1e-4, "tail axis {c}");
                }
                let fm = f.iter().map(|c| c * c).sum::<f64>().sqrt();
                assert!((a.shaft_length + a.head_length - 0.01 * fm).abs() < 1e-5);
                // Rotating +x by the arrow's quaternion gives the force direction.
                let o = a.pose.orientation;
                let dir = [
                    1.0 - 2.0 * (o.y * o.y + o.z * o.z),
                    2.0 * (o.x * o.y + o.w * o.z),
                    2.0 * (o.x * o.z - o.w * o.y),
                ];
                for c in 0..3 {
                    assert!((dir[c] - f[c] / fm).abs() < 1e-5, "direction axis {c}");
                }
            }
        }
    }
    let arrows = msgs["/scene/forces"]
        .iter()
        .filter(|(_, v)| !v["entities"].as_array().unwrap().is_empty())
        .count();
    assert_eq!(arrows, FORCE_ON.step_by(EVERY).count());

    // /scene/commands: one sphere at the commanded position.
    for (_, v) in &msgs["/scene/commands"] {
        let up: SceneUpdate = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(up.entities.len(), 1);
        let s = &up.entities[0].spheres;
        assert_eq!(s.len(), 1);
        let p = [
            s[0].pose.position.x,
            s[0].pose.position.y,
            s[0].pose.position.z,
        ];
        assert_eq!(p, [0.3, 0.2, 0.9]);
        assert_eq!(up.entities[0].metadata[0].value, "left_hand_target");
    }

    // /joint_states: names in model order, positions = state.q; /joint_targets: the stand pose.
    let pose = g1::stand_pose(&model);
    let joint_msgs = msgs["/joint_states"].iter().zip(&msgs["/joint_targets"]);
    for (((_, v), (_, vt)), e) in joint_msgs.zip(&expected) {
        let js: JointStates = serde_json::from_value(v.clone()).unwrap();
        let targets: JointStates = serde_json::from_value(vt.clone()).unwrap();
        assert_eq!(js.joints.len(), model.n_joints());
        assert_eq!(targets.joints.len(), model.n_joints());
        for (j, (s, t)) in js.joints.iter().zip(&targets.joints).enumerate() {
            assert_eq!(s.name, model.joints[j].name);
            assert_eq!(t.name, model.joints[j].name);
            assert!((s.position.unwrap() - e.q[j]).abs() < 1e-6);
            assert!((t.position.unwrap() - pose[j]).abs() < 1e-6);
            assert!(s.velocity.unwrap().is_finite() && s.effort.unwrap().is_finite());
            assert_eq!((t.velocity, t.effort), (None, None));
        }
    }

    // /scene/geometry every frame, entities on body frames that /tf provides, plus the ground.
    let links: Vec<&str> = model.bodies.iter().map(|b| b.name.as_str()).collect();
    for (_, v) in &msgs["/scene/geometry"] {
        let up: SceneUpdate = serde_json::from_value(v.clone()).unwrap();
        for ent in &up.entities {
            assert!(ent.frame_id == "world" || links.contains(&ent.frame_id.as_str()));
            assert!(ent.frame_locked);
            assert_eq!((ent.lifetime.sec, ent.lifetime.nsec), (0, 0));
        }
    }
}

#[test]
fn geometry_once_and_primitive_counts() {
    let dir = temp_dir("geometry");
    let path = dir.join("once.mcap");
    let options = RecordOptions {
        geometry: GeometryMode::Once,
        every: EVERY,
        ..RecordOptions::default()
    };
    let (model, expected) = record_batch(&path, options);
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    assert_eq!(msgs["/tf"].len(), expected.len());
    assert_eq!(msgs["/scene/geometry"].len(), 1, "geometry written once");
    let up: SceneUpdate = serde_json::from_value(msgs["/scene/geometry"][0].1.clone()).unwrap();
    let (mut spheres, mut capsules, mut boxes) = (0, 0, 0);
    for g in &model.geoms {
        match g.shape {
            Shape::Sphere { .. } => spheres += 1,
            Shape::Capsule { .. } => capsules += 1,
            Shape::Box { .. } => boxes += 1,
        }
    }
    assert!(!model.geoms.is_empty());
    let count = |f: fn(&record::SceneEntity) -> usize| up.entities.iter().map(f).sum::<usize>();
    assert_eq!(count(|e| e.spheres.len()), spheres + 2 * capsules);
    assert_eq!(count(|e| e.cylinders.len()), capsules);
    assert_eq!(count(|e| e.cubes.len()), boxes + 1, "boxes + the ground");
    let ground = up.entities.iter().find(|e| e.id == "ground").unwrap();
    assert_eq!(ground.frame_id, "world");
    let c = &ground.cubes[0];
    assert!(
        (c.pose.position.z + 0.5 * c.size.z).abs() < 1e-9,
        "top face at z = 0"
    );
    // A capsule's cylinder has the capsule's diameter and segment length, on its body's frame.
    let (gi, g) = model
        .geoms
        .iter()
        .enumerate()
        .find(|(_, g)| matches!(g.shape, Shape::Capsule { .. }))
        .unwrap();
    let Shape::Capsule {
        radius,
        half_length,
    } = g.shape
    else {
        unreachable!()
    };
    let ent = up
        .entities
        .iter()
        .find(|e| e.frame_id == model.bodies[g.body].name)
        .unwrap_or_else(|| panic!("entity for geom {gi}"));
    assert!(ent.cylinders.iter().any(|c| {
        (c.size.x - 2.0 * radius).abs() < 1e-6
            && (c.size.z - 2.0 * half_length).abs() < 1e-6
            && (c.pose.position.x - g.pose.pos[0]).abs() < 1e-6
    }));
}

#[test]
fn perturbed_stand_shows_the_push_between_1_and_2_s() {
    let dir = temp_dir("stand");
    let path = dir.join("stand.mcap");
    let cfg = record::PerturbedStand {
        seconds: 2.5,
        record_every: 10,
        ..record::PerturbedStand::default()
    };
    let frames = record::record_perturbed_stand(&path, &cfg).expect("record");
    assert_eq!(frames, 51, "0 to 2.5 s every 0.05 s");
    let msgs = read_messages(&std::fs::read(&path).unwrap());
    for topic in [
        "/tf",
        "/scene/geometry",
        "/scene/forces",
        "/scene/commands",
        "/joint_states",
        "/joint_targets",
    ] {
        assert_eq!(msgs[topic].len(), 51, "{topic}");
    }
    for (t_ns, v) in &msgs["/scene/forces"] {
        let t = *t_ns as f64 * 1e-9;
        let up: SceneUpdate = serde_json::from_value(v.clone()).unwrap();
        let on = (1.0 - 1e-9..2.0 - 1e-9).contains(&t);
        assert_eq!(!up.entities.is_empty(), on, "t = {t}");
        if on {
            let a = &up.entities[0].arrows[0];
            assert!(
                (a.shaft_length + a.head_length - 0.2).abs() < 1e-6,
                "20 N × 0.01 m/N"
            );
            // +x rotated onto +y: 90° about z.
            let o = a.pose.orientation;
            let h = std::f64::consts::FRAC_1_SQRT_2;
            assert!(
                (o.z - h).abs() < 1e-6 && (o.w - h).abs() < 1e-6,
                "along +y: {o:?}"
            );
        }
    }
    // Still standing at the end: pelvis high and upright.
    let tf: FrameTransforms =
        serde_json::from_value(msgs["/tf"].last().unwrap().1.clone()).unwrap();
    assert!(tf.transforms[0].translation.z > 0.6);
    let r = tf.transforms[0].rotation;
    assert!(r.w.abs() > 0.99);
    // Two hand targets.
    let up: SceneUpdate = serde_json::from_value(msgs["/scene/commands"][0].1.clone()).unwrap();
    assert_eq!(up.entities[0].spheres.len(), 2);
}

#[test]
fn errors_are_reported() {
    let dir = temp_dir("errors");
    let model = g1_model();
    let mut state = State::new(&model, 2);
    let mut data = Data::new(&model, &state);
    scenario::setup_stand(&model, &mut state, &mut data);
    let bad = RecordOptions {
        every: 0,
        ..RecordOptions::default()
    };
    assert!(matches!(
        Recorder::create_with(&dir.join("x.mcap"), &model, bad),
        Err(RecordError::InvalidOption(_))
    ));
    assert!(matches!(
        Recorder::create(&dir.join("missing/dir/x.mcap"), &model),
        Err(RecordError::Create { .. })
    ));
    let mut rec = Recorder::create(&dir.join("e.mcap"), &model).unwrap();
    assert!(matches!(
        rec.write_frame(0.0, &model, &state, &data, 2, &[]),
        Err(RecordError::EnvOutOfRange { env: 2, n_envs: 2 })
    ));
    assert!(matches!(
        rec.write_frame(f64::NAN, &model, &state, &data, 0, &[]),
        Err(RecordError::BadTime(_))
    ));
    rec.write_frame(0.0, &model, &state, &data, 0, &[]).unwrap();
    assert_eq!(rec.finish().unwrap(), 1);
    assert!(matches!(rec.finish(), Err(RecordError::Finished)));
    assert!(matches!(
        rec.write_frame(0.1, &model, &state, &data, 0, &[]),
        Err(RecordError::Finished)
    ));
    // A recorder dropped without finish still leaves a readable file with a summary.
    let path = dir.join("dropped.mcap");
    {
        let mut rec = Recorder::create(&path, &model).unwrap();
        rec.write_frame(0.0, &model, &state, &data, 1, &[]).unwrap();
    }
    let bytes = std::fs::read(&path).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some());
    assert_eq!(read_messages(&bytes)["/tf"].len(), 1);
}

/// Regenerates the committed `experiments/recordings/perturbed_stand.mcap` (3 s, 20 N along +y on
/// the left hand from 1 s to 2 s, 50 Hz): `cargo test --release --workspace --test record -- --ignored`.
#[test]
#[ignore = "writes the committed recording under experiments/recordings"]
fn regenerate_committed_recording() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/recordings");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("perturbed_stand.mcap");
    let frames =
        record::record_perturbed_stand(&path, &record::PerturbedStand::default()).expect("record");
    assert_eq!(frames, 151);
    let bytes = std::fs::read(&path).unwrap();
    println!("{}: {frames} frames, {} bytes", path.display(), bytes.len());
    assert!(bytes.len() < 2_000_000);
}
