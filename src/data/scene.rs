//! The `/scene` topic: each recorded step as a `foxglove.SceneUpdate` (the published
//! Foxglove schema, JSON encoding), so a recording plays as the moving robot in Foxglove's
//! 3D panel. One entity, `robot` in frame `world`, holding a primitive per geom: boxes as
//! cubes, spheres and ellipsoids as spheres, cylinders as cylinders, capsules as a
//! cylinder with a sphere at each end, the ground plane as a thin wide cube.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};

use crate::env::Geom;

/// The topic.
pub const SCENE_TOPIC: &str = "/scene";
/// The schema name Foxglove recognises.
pub const SCENE_SCHEMA: &str = "foxglove.SceneUpdate";

/// MuJoCo's geom types (`mjtGeom`).
mod kind {
    pub const PLANE: i32 = 0;
    pub const SPHERE: i32 = 2;
    pub const CAPSULE: i32 = 3;
    pub const ELLIPSOID: i32 = 4;
    pub const CYLINDER: i32 = 5;
    pub const BOX: i32 = 6;
}

/// Half-size of the drawn ground where the model's plane is infinite (size 0), metres.
const GROUND_HALF: f64 = 50.0;

/// The scene of one step at simulated time `time` (seconds since the recording began).
pub fn scene_update(time: f64, geoms: &[Geom]) -> Value {
    let (mut cubes, mut spheres, mut cylinders) = (Vec::new(), Vec::new(), Vec::new());
    for g in geoms {
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&g.rotation));
        let q = UnitQuaternion::from_rotation_matrix(&rotation);
        let at = |offset: f64| {
            let p = Vector3::from(g.position) + rotation * Vector3::new(0.0, 0.0, offset);
            pose([p.x, p.y, p.z], &q)
        };
        let [a, b, c] = g.shape.size;
        let color = color(g.shape.rgba);
        match g.shape.kind {
            kind::BOX => cubes.push(json!({
                "pose": at(0.0), "size": vector([2.0 * a, 2.0 * b, 2.0 * c]), "color": color,
            })),
            kind::PLANE => {
                let half = |s: f64| if s > 0.0 { s } else { GROUND_HALF };
                cubes.push(json!({
                    "pose": at(-0.005),
                    "size": vector([2.0 * half(a), 2.0 * half(b), 0.01]),
                    "color": color,
                }))
            }
            kind::SPHERE => spheres.push(json!({
                "pose": at(0.0), "size": vector([2.0 * a; 3]), "color": color,
            })),
            kind::ELLIPSOID => spheres.push(json!({
                "pose": at(0.0), "size": vector([2.0 * a, 2.0 * b, 2.0 * c]), "color": color,
            })),
            kind::CYLINDER | kind::CAPSULE => {
                cylinders.push(json!({
                    "pose": at(0.0), "size": vector([2.0 * a, 2.0 * a, 2.0 * b]),
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": color,
                }));
                if g.shape.kind == kind::CAPSULE {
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
