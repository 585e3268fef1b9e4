//! JSON Schemas of the recorded messages: Foxglove's well-known types (the fields
//! this crate writes, as Foxglove's schema reference defines them) and Starling's own.

use serde_json::{json, Value};

fn num() -> Value {
    json!({"type": "number"})
}

fn int() -> Value {
    json!({"type": "integer"})
}

fn string() -> Value {
    json!({"type": "string"})
}

fn object(props: Value) -> Value {
    json!({"type": "object", "properties": props})
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

fn time() -> Value {
    object(json!({"sec": int(), "nsec": int()}))
}

fn vector3() -> Value {
    object(json!({"x": num(), "y": num(), "z": num()}))
}

fn quaternion() -> Value {
    object(json!({"x": num(), "y": num(), "z": num(), "w": num()}))
}

fn pose() -> Value {
    object(json!({"position": vector3(), "orientation": quaternion()}))
}

fn color() -> Value {
    object(json!({"r": num(), "g": num(), "b": num(), "a": num()}))
}

fn scene_entity() -> Value {
    object(json!({
        "timestamp": time(),
        "frame_id": string(),
        "id": string(),
        "lifetime": time(),
        "frame_locked": {"type": "boolean"},
        "metadata": array(object(json!({"key": string(), "value": string()}))),
        "arrows": array(object(json!({
            "pose": pose(), "shaft_length": num(), "shaft_diameter": num(),
            "head_length": num(), "head_diameter": num(), "color": color(),
        }))),
        "cubes": array(object(json!({"pose": pose(), "size": vector3(), "color": color()}))),
        "spheres": array(object(json!({"pose": pose(), "size": vector3(), "color": color()}))),
        "cylinders": array(object(json!({
            "pose": pose(), "size": vector3(), "bottom_scale": num(), "top_scale": num(),
            "color": color(),
        }))),
        "lines": array(object(json!({
            "type": {"type": "integer", "enum": [0, 1, 2]},
            "pose": pose(), "thickness": num(), "scale_invariant": {"type": "boolean"},
            "points": array(vector3()), "color": color(), "colors": array(color()),
            "indices": array(int()),
        }))),
    }))
}

fn state() -> Value {
    json!({
        "type": ["object", "null"],
        "description": "position ENU (m), velocity ENU (m/s), attitude (w, x, y, z; body FLU to ENU), angular velocity FLU (rad/s), rotor speeds (rad/s)",
        "properties": {
            "p": array(num()), "v": array(num()), "q": array(num()), "w": array(num()),
            "r": array(num()),
        },
    })
}

/// The JSON Schema (as text) of message type `name`.
pub fn json_schema(name: &str) -> String {
    let s = match name {
        "foxglove.SceneUpdate" => object(json!({
            "deletions": array(object(json!({
                "timestamp": time(), "type": {"type": "integer", "enum": [0, 1]}, "id": string(),
            }))),
            "entities": array(scene_entity()),
        })),
        "foxglove.FrameTransforms" => object(json!({
            "transforms": array(object(json!({
                "timestamp": time(), "parent_frame_id": string(), "child_frame_id": string(),
                "translation": vector3(), "rotation": quaternion(),
            }))),
        })),
        "foxglove.Log" => object(json!({
            "timestamp": time(),
            "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "message": string(), "name": string(), "file": string(), "line": int(),
        })),
        "starling.Episode" => object(json!({
            "episode": int(),
            "seed": {"type": "string", "description": "episode seed (u64, decimal)"},
            "sat_out": array(int()),
            "reset": {"type": ["array", "null"], "items": state()},
        })),
        "starling.TickInput" => object(json!({
            "episode": int(), "tick": int(), "failsafe": array(int()), "landed": array(int()),
            "states": array(state()),
        })),
        "starling.VehicleState" => object(json!({
            "uav": int(), "episode": int(), "tick": int(),
            "stamp_s": {"type": "number", "description": "the autopilot's timestamp, UNIX s"},
            "flying": {"type": "boolean"},
            "position_enu_m": array(num()), "velocity_enu_m_s": array(num()),
            "attitude_wxyz": array(num()), "angular_velocity_flu_rad_s": array(num()),
        })),
        "starling.VehicleSetpoint" => object(json!({
            "uav": int(),
            "kind": {"type": "string", "enum": ["velocity", "attitude", "position"]},
            "velocity_enu_m_s": array(num()),
            "yaw_enu_rad": {"type": ["number", "null"]},
            "yaw_rate_rad_s": {"type": ["number", "null"]},
            "attitude_wxyz": array(num()), "thrust_normalised": num(),
            "position_enu_m": array(num()),
        })),
        _ => object(json!({"episode": int(), "metrics": {"type": "object"}})),
    };
    let mut s = s;
    s["title"] = Value::String(name.to_string());
    s["$schema"] = Value::String("https://json-schema.org/draft/2020-12/schema".to_string());
    s.to_string()
}
