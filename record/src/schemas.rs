//! JSON Schemas of Starling's own recorded messages (Foxglove's well-known types are
//! protobuf: [`crate::pb`]).

use serde_json::{json, Value};

fn num() -> Value {
    json!({"type": "number"})
}

fn int() -> Value {
    json!({"type": "integer"})
}

fn object(props: Value) -> Value {
    json!({"type": "object", "properties": props})
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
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
        "starling.Episode" => object(json!({
            "episode": int(),
            "seed": {"type": "string", "description": "episode seed (u64, decimal)"},
            "sat_out": array(int()),
            "reset": {"type": ["array", "null"], "items": state()},
        })),
        "starling.TickInput" => object(json!({
            "episode": int(), "tick": int(), "failsafe": array(int()), "landed": array(int()),
            "states": array(state()),
            "actions": {
                "type": "array",
                "description": "velocity setpoints ENU (m/s), one per drone, null for a drone no longer flying (the model's own physics; else `states`)",
                "items": {"type": ["array", "null"], "items": num()},
            },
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
