//! The `/scene` and `/tf` topics: each recorded step as a `foxglove.SceneUpdate` and a
//! `foxglove.FrameTransforms` (the published Foxglove schemas, JSON encoding), so a
//! recording plays as the moving robot in Foxglove's 3D panel, which can follow the robot's
//! frame. One entity, `robot` in frame `world`, holding a primitive per geom: boxes as
//! cubes, spheres and ellipsoids as spheres, cylinders as cylinders, capsules as a
//! cylinder with a sphere at each end, the ground plane as a thin wide cube; and the
//! transform from `world` to `robot`, the root body's frame.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};

use crate::env::Geom;
use crate::sim::GeomKind;

/// The scene topic.
pub const SCENE_TOPIC: &str = "/scene";
/// The scene's schema name, which Foxglove recognises.
pub const SCENE_SCHEMA: &str = "foxglove.SceneUpdate";
/// The transform topic.
pub const TF_TOPIC: &str = "/tf";
/// The transforms' schema name, which Foxglove recognises.
pub const TF_SCHEMA: &str = "foxglove.FrameTransforms";
/// The frame of the robot's root body, which a 3D panel follows.
pub const ROBOT_FRAME: &str = "robot";

/// The least half-size of the drawn ground, metres: the experts run up to 350 m in an
/// episode, beyond the models' planes (40 m), so the ground is drawn to cover the run.
const GROUND_HALF: f64 = 500.0;

/// Colours of the bodies whose geoms the model leaves at MuJoCo's default grey, by body
/// (cycled): the torso and each limb apart.
const BODY_COLORS: [[f32; 4]; 6] = [
    [0.85, 0.55, 0.25, 1.0],
    [0.30, 0.55, 0.85, 1.0],
    [0.40, 0.75, 0.40, 1.0],
    [0.80, 0.35, 0.45, 1.0],
    [0.65, 0.50, 0.85, 1.0],
    [0.85, 0.80, 0.35, 1.0],
];
/// The ground's colour where the model leaves it grey.
const GROUND_COLOR: [f32; 4] = [0.30, 0.33, 0.36, 1.0];

/// One step drawn: its `foxglove.SceneUpdate` and its `foxglove.FrameTransforms`.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The `/scene` message.
    pub update: Value,
    /// The `/tf` message.
    pub transforms: Value,
}

/// The scene of one step at simulated time `time` (seconds since the recording began): its
/// geoms and the root body's pose (position, quaternion w x y z).
pub fn scene(time: f64, geoms: &[Geom], (position, [w, x, y, z]): ([f64; 3], [f64; 4])) -> Scene {
    let transforms = json!({
        "transforms": [{
            "timestamp": timestamp(time),
            "parent_frame_id": "world",
            "child_frame_id": ROBOT_FRAME,
            "translation": vector(position),
            "rotation": {"x": x, "y": y, "z": z, "w": w},
        }],
    });
    Scene {
        update: scene_update(time, geoms),
        transforms,
    }
}

/// The colour a geom is drawn in: the model's, or its body's from [`BODY_COLORS`] (the
/// ground's [`GROUND_COLOR`]) where the model sets none.
fn geom_color(g: &Geom) -> [f32; 4] {
    if g.shape.colored {
        g.shape.rgba
    } else if g.shape.kind == GeomKind::Plane || g.shape.body == 0 {
        GROUND_COLOR
    } else {
        BODY_COLORS[(g.shape.body - 1) % BODY_COLORS.len()]
    }
}

/// The `foxglove.SceneUpdate` of one step at simulated time `time`.
fn scene_update(time: f64, geoms: &[Geom]) -> Value {
    let (mut cubes, mut spheres, mut cylinders) = (Vec::new(), Vec::new(), Vec::new());
    for g in geoms {
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&g.rotation));
        let q = UnitQuaternion::from_rotation_matrix(&rotation);
        let at = |offset: f64| {
            let p = Vector3::from(g.position) + rotation * Vector3::new(0.0, 0.0, offset);
            pose([p.x, p.y, p.z], &q)
        };
        let [a, b, c] = g.shape.size;
        let color = color(geom_color(g));
        match g.shape.kind {
            GeomKind::Box => cubes.push(json!({
                "pose": at(0.0), "size": vector([2.0 * a, 2.0 * b, 2.0 * c]), "color": color,
            })),
            GeomKind::Plane => {
                let half = |s: f64| s.max(GROUND_HALF);
                cubes.push(json!({
                    "pose": at(-0.005),
                    "size": vector([2.0 * half(a), 2.0 * half(b), 0.01]),
                    "color": color,
                }))
            }
            GeomKind::Sphere => spheres.push(json!({
                "pose": at(0.0), "size": vector([2.0 * a; 3]), "color": color,
            })),
            GeomKind::Ellipsoid => spheres.push(json!({
                "pose": at(0.0), "size": vector([2.0 * a, 2.0 * b, 2.0 * c]), "color": color,
            })),
            GeomKind::Cylinder | GeomKind::Capsule => {
                cylinders.push(json!({
                    "pose": at(0.0), "size": vector([2.0 * a, 2.0 * a, 2.0 * b]),
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": color,
                }));
                if g.shape.kind == GeomKind::Capsule {
                    for end in [-b, b] {
                        spheres.push(json!({
                            "pose": at(end), "size": vector([2.0 * a; 3]), "color": color,
                        }));
                    }
                }
            }
            // Meshes and height fields are not drawn.
            _ => {}
        }
    }
    let stamp = timestamp(time);
    json!({
        "deletions": [],
        "entities": [{
            "timestamp": stamp,
            "frame_id": "world",
            "id": "robot",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": false,
            "metadata": [],
            "arrows": [],
            "cubes": cubes,
            "spheres": spheres,
            "cylinders": cylinders,
            "lines": [],
            "triangles": [],
            "texts": [],
            "models": [],
        }],
    })
}

/// The JSON Schema stored with the topic: the top of `foxglove.SceneUpdate`, whose name
/// is what Foxglove reads; the full published schema is Foxglove's.
pub fn scene_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCENE_SCHEMA,
        "description": "An update to the entities displayed in a 3D scene (Foxglove's \
                        SceneUpdate): the robot's geoms at the state before each step.",
        "type": "object",
        "properties": {
            "deletions": {"type": "array"},
            "entities": {"type": "array"},
        },
        "required": ["deletions", "entities"],
    })
}

/// The JSON Schema stored with the `/tf` topic: the top of `foxglove.FrameTransforms`.
pub fn tf_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": TF_SCHEMA,
        "description": "Transforms between frames (Foxglove's FrameTransforms): the robot's \
                        root body in the world at the state before each step.",
        "type": "object",
        "properties": {"transforms": {"type": "array"}},
        "required": ["transforms"],
    })
}

fn vector([x, y, z]: [f64; 3]) -> Value {
    json!({"x": x, "y": y, "z": z})
}

fn pose(position: [f64; 3], q: &UnitQuaternion<f64>) -> Value {
    json!({
        "position": vector(position),
        "orientation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
    })
}

fn color([r, g, b, a]: [f32; 4]) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

/// `{sec, nsec}` of a time in seconds (non-negative).
fn timestamp(time: f64) -> Value {
    let ns = (time.max(0.0) * 1e9).round() as u64;
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}
