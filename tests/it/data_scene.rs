//! The scene in a recording: `record --scene` draws the recorded states as Foxglove
//! primitives and transforms, and the shipped Foxglove layout names what it holds.

use std::fs;

use causil::data::Recording;
use causil::env::EnvName;

use super::data::record_lqg;

/// Asserts that `value` has every key in `keys`.
fn has_keys(value: &serde_json::Value, keys: &[&str], what: &str) {
    for key in keys {
        assert!(value.get(key).is_some(), "{what} lacks {key}: {value}");
    }
}

/// A primitive's pose, size and colour, with the fields the published
/// `foxglove.SceneUpdate` schema requires.
fn check_primitive(p: &serde_json::Value, extra: &[&str]) {
    has_keys(p, &["pose", "size", "color"], "primitive");
    has_keys(p, extra, "primitive");
    has_keys(&p["pose"], &["position", "orientation"], "pose");
    has_keys(&p["pose"]["position"], &["x", "y", "z"], "position");
    has_keys(
        &p["pose"]["orientation"],
        &["x", "y", "z", "w"],
        "orientation",
    );
    has_keys(&p["size"], &["x", "y", "z"], "size");
    has_keys(&p["color"], &["r", "g", "b", "a"], "color");
}

/// `record --scene`: a `/scene` message per step in the published `foxglove.SceneUpdate`
/// shape (every field its schema requires), whose cylinders (the half-cheetah's capsules)
/// sit where MuJoCo's forward kinematics of the recorded qpos puts the capsule geoms, with
/// their orientation; the rest of the file reads as before.
#[test]
fn the_scene_topic_draws_the_recorded_states() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene.mcap");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_causil"))
        .args([
            "record", "--env", "half-cheetah", "--episodes", "1", "--scene", "-o",
        ])
        .arg(&path)
        .output()
        .unwrap();
    crate::common::assert_ok(&out);
    let recording = Recording::open(&path).unwrap();
    assert!(recording.info.scene);
    let steps = &recording.episodes[0].steps;
    let bytes = fs::read(&path).unwrap();
    let topic = |name: &str| -> Vec<(String, serde_json::Value)> {
        mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == name)
            .map(|m| {
                let schema = m.channel.schema.as_ref().unwrap().name.clone();
                (schema, serde_json::from_slice(&m.data).unwrap())
            })
            .collect()
    };
    let scenes = topic("/scene");
    assert_eq!(scenes.len(), steps.len());
    check_transforms(&topic("/tf"), steps, &scenes);
    let mut env = EnvName::HalfCheetah.make(None).unwrap();
    let capsules = 8; // torso, head, and three segments per leg
    for (i, (step, (schema, scene))) in steps.iter().zip(&scenes).enumerate() {
        assert_eq!(schema, "foxglove.SceneUpdate");
        has_keys(scene, &["deletions", "entities"], "SceneUpdate");
        let entity = &scene["entities"][0];
        has_keys(
            entity,
            &[
                "timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows",
                "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models",
            ],
            "SceneEntity",
        );
        let nsec = entity["timestamp"]["nsec"].as_u64().unwrap();
        assert!(nsec < 1_000_000_000 && entity["timestamp"]["sec"].is_u64());
        let cylinders = entity["cylinders"].as_array().unwrap();
        assert_eq!(cylinders.len(), capsules);
        assert_eq!(entity["spheres"].as_array().unwrap().len(), 2 * capsules);
        assert_eq!(entity["cubes"].as_array().unwrap().len(), 1, "the floor");
        for c in cylinders {
            check_primitive(c, &["bottom_scale", "top_scale"]);
        }
        for p in entity["spheres"]
            .as_array()
            .unwrap()
            .iter()
            .chain(entity["cubes"].as_array().unwrap())
        {
            check_primitive(p, &[]);
        }
        // Poses against the kinematics on every 97th step.
        if i % 97 != 0 {
            continue;
        }
        env.restore(step.state.as_ref().unwrap()).unwrap();
        let geoms: Vec<_> = env
            .geoms()
            .into_iter()
            .filter(|g| g.shape.kind == causil::sim::GeomKind::Capsule)
            .collect();
        for (g, c) in geoms.iter().zip(cylinders) {
            let p = &c["pose"]["position"];
            let at = [&p["x"], &p["y"], &p["z"]].map(|v| v.as_f64().unwrap());
            for k in 0..3 {
                assert!(
                    (at[k] - g.position[k]).abs() < 1e-12,
                    "{at:?} vs {:?}",
                    g.position
                );
            }
            let o = &c["pose"]["orientation"];
            let [x, y, z, w] = [&o["x"], &o["y"], &o["z"], &o["w"]].map(|v| v.as_f64().unwrap());
            // The quaternion's rotation matrix, row-major, against MuJoCo's geom_xmat.
            let m = [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ];
            for k in 0..9 {
                assert!(
                    (m[k] - g.rotation[k]).abs() < 1e-9,
                    "{m:?} vs {:?}",
                    g.rotation
                );
            }
        }
    }
}

/// The `/tf` topic of a half-cheetah recording: one `foxglove.FrameTransforms` per step,
/// world to `robot` at the root body's pose, which moves with the root's x slide (qpos[0]);
/// the geoms are coloured by body (the model sets no colours), and the drawn floor covers
/// the whole run.
fn check_transforms(
    tfs: &[(String, serde_json::Value)],
    steps: &[causil::data::rollout::StepRecord],
    scenes: &[(String, serde_json::Value)],
) {
    assert_eq!(tfs.len(), steps.len());
    let mut env = EnvName::HalfCheetah.make(None).unwrap();
    let x0 = tfs[0].1["transforms"][0]["translation"]["x"]
        .as_f64()
        .unwrap();
    let qpos0 = steps[0].state.as_ref().unwrap().qpos[0];
    let mut farthest: f64 = 0.0;
    for (i, ((schema, tf), step)) in tfs.iter().zip(steps).enumerate() {
        assert_eq!(schema, "foxglove.FrameTransforms");
        let t = &tf["transforms"][0];
        has_keys(
            t,
            &[
                "timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation",
            ],
            "FrameTransform",
        );
        assert_eq!(
            (t["parent_frame_id"].as_str(), t["child_frame_id"].as_str()),
            (Some("world"), Some("robot"))
        );
        let state = step.state.as_ref().unwrap();
        let x = t["translation"]["x"].as_f64().unwrap();
        assert!((x - x0 - (state.qpos[0] - qpos0)).abs() < 1e-9, "step {i}");
        farthest = farthest.max(x.abs());
        if i % 97 == 0 {
            env.restore(state).unwrap();
            let (p, [w, qx, qy, qz]) = env.root_pose();
            let r = &t["rotation"];
            let got = [&r["w"], &r["x"], &r["y"], &r["z"]].map(|v| v.as_f64().unwrap());
            assert_eq!(got, [w, qx, qy, qz]);
            assert_eq!(t["translation"]["z"].as_f64().unwrap(), p[2]);
        }
    }
    let entity = &scenes[0].1["entities"][0];
    let color = |p: &serde_json::Value| p["color"].to_string();
    let limbs: std::collections::BTreeSet<String> = entity["cylinders"]
        .as_array()
        .unwrap()
        .iter()
        .map(color)
        .collect();
    assert!(limbs.len() >= 4, "limbs in {} colours", limbs.len());
    let floor = &entity["cubes"][0];
    assert!(!limbs.contains(&color(floor)));
    let half = floor["size"]["x"].as_f64().unwrap() / 2.0;
    assert!(
        half > farthest,
        "the floor's half-size {half} against a run to {farthest}"
    );
}

/// The Foxglove layout in the repository follows the frame the `/tf` topic publishes and
/// plots fields the `/step` messages have.
#[test]
fn the_foxglove_layout_names_what_a_scene_recording_holds() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = fs::read_to_string(root.join("foxglove/layout.json")).unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).unwrap();
    let config = layout["configById"].as_object().unwrap();
    let three_d = config
        .iter()
        .find(|(id, _)| id.starts_with("3D!"))
        .unwrap()
        .1;
    assert_eq!(three_d["followTf"], causil::data::scene::ROBOT_FRAME);
    let topics: Vec<&String> = three_d["topics"].as_object().unwrap().keys().collect();
    assert_eq!(topics, ["/scene", "/tf"]);
    let dir = tempfile::tempdir().unwrap();
    let recording = record_lqg(&dir.path().join("r.mcap"), 1, 3);
    let bytes = fs::read(&recording).unwrap();
    let step = crate::common::first_message(&bytes, "/step");
    let mut plotted = 0;
    for (_, panel) in config.iter().filter(|(id, _)| id.starts_with("Plot!")) {
        for path in panel["paths"].as_array().unwrap() {
            let value = path["value"].as_str().unwrap();
            let field = value.strip_prefix("/step.").expect("a /step field");
            let mut v = &step;
            for part in field.split('.') {
                v = match part.split_once('[') {
                    Some((name, index)) => {
                        &v[name][index.trim_end_matches(']').parse::<usize>().unwrap()]
                    }
                    None => &v[part],
                };
            }
            assert!(v.is_number(), "{value} is not a number of a /step message");
            plotted += 1;
        }
    }
    assert!(plotted >= 6, "{plotted} plotted fields");
}
