//! Access control for a locked-down deployment: who may write which key.
//!
//! With mutual TLS every process that reaches the router shows a certificate signed by the
//! deployment's CA, and zenoh's access control names the subject by the certificate's
//! common name. [`agent_acl`] is the router's `access_control` section for the agents of
//! one swarm (the sim-server inserts it with `--zenoh-acl`):
//!
//! - the agent of drone i shows a certificate with common name [`agent_common_name`]`(i)`
//!   (`agent-<i>`); it may **put** only on its own setpoint key
//!   (`<prefix>/<swarm>/uav/<i>/setpoint`) and hold only its own liveliness token
//!   (`<prefix>/<swarm>/alive/agent/<i>`);
//! - it may subscribe, query and watch liveliness anywhere in its swarm
//!   (`<prefix>/<swarm>/**`), and the router delivers it that swarm's samples, replies and
//!   liveliness tokens: what it reads is not restricted, what it writes is;
//! - it may not declare a queryable (so it cannot answer the mission query), delete, or
//!   put anything else; anything not allowed is denied (`default_permission: "deny"`), and
//!   so is every other swarm, every other key and every client without such a certificate.
//!
//! The router is the sim-server itself (its own session is not subject to the rules, as
//! zenoh applies them to the links of remote processes), so it is the deployment's trusted
//! party.

use std::fmt::Write;

use crate::keys::{Keys, Role};

/// The certificate common name of drone `id`'s agent: `agent-<id>`.
pub fn agent_common_name(id: u32) -> String {
    format!("agent-{id}")
}

/// The JSON5 `access_control` section (see the [module docs](self)) for the agents of
/// drones `0..agents` of the swarm `keys` names.
pub fn agent_acl(keys: &Keys, agents: u32) -> String {
    let all = format!("{}/{}/**", keys.prefix(), keys.swarm());
    let mut rules = String::new();
    let mut subjects = String::new();
    let mut policies = String::new();
    // Keys are validated by `Keys::new` (no quotes or backslashes), so they can be
    // written into JSON strings as they are.
    let _ = write!(
        rules,
        r#"{{ id: "agents-read", permission: "allow", flows: ["ingress", "egress"],
  messages: ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"],
  key_exprs: ["{all}"] }},
{{ id: "agents-receive", permission: "allow", flows: ["egress"],
  messages: ["put", "reply", "liveliness_token"], key_exprs: ["{all}"] }},
"#
    );
    for i in 0..agents {
        let cn = agent_common_name(i);
        let _ = write!(
            rules,
            r#"{{ id: "{cn}-writes", permission: "allow", flows: ["ingress"], messages: ["put"],
  key_exprs: ["{}"] }},
{{ id: "{cn}-alive", permission: "allow", flows: ["ingress"], messages: ["liveliness_token"],
  key_exprs: ["{}"] }},
"#,
            keys.setpoint(i),
            keys.alive(Role::Agent, i)
        );
        let _ = writeln!(
            subjects,
            r#"{{ id: "{cn}", cert_common_names: ["{cn}"] }},"#
        );
        let _ = writeln!(
            policies,
            r#"{{ rules: ["agents-read", "agents-receive", "{cn}-writes", "{cn}-alive"], subjects: ["{cn}"] }},"#
        );
    }
    format!(
        "{{ enabled: true, default_permission: \"deny\",\nrules: [\n{rules}],\nsubjects: [\n{subjects}],\npolicies: [\n{policies}] }}"
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_acl_is_a_valid_zenoh_section_with_one_subject_per_agent() {
        let keys = Keys::new("starling", "demo").unwrap();
        let text = agent_acl(&keys, 3);
        // zenoh itself accepts it.
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &text)
            .unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(c.get_json("access_control/enabled").unwrap(), "true");
        assert_eq!(
            c.get_json("access_control/default_permission").unwrap(),
            "\"deny\""
        );
        // Read back as JSON: 2 shared rules + 2 per agent, a subject and a policy each.
        let v: serde_json::Value =
            serde_json::from_str(&c.get_json("access_control").unwrap()).unwrap();
        assert_eq!(v["rules"].as_array().unwrap().len(), 2 + 2 * 3);
        assert_eq!(v["subjects"].as_array().unwrap().len(), 3);
        assert_eq!(v["policies"].as_array().unwrap().len(), 3);
        let writes = v["rules"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["id"] == "agent-2-writes")
            .unwrap();
        assert_eq!(
            writes["key_exprs"],
            serde_json::json!(["starling/demo/uav/2/setpoint"])
        );
        assert_eq!(writes["messages"], serde_json::json!(["put"]));
        assert_eq!(writes["flows"], serde_json::json!(["ingress"]));
        assert_eq!(v["subjects"][1]["id"], "agent-1");
        assert_eq!(
            v["subjects"][1]["cert_common_names"],
            serde_json::json!(["agent-1"])
        );
        // Only the common name: any interface, protocol, user.
        assert!(v["subjects"][1]["interfaces"].is_null());
        // No agent may put anywhere else: the only put-ingress rules are the own-key ones.
        for r in v["rules"].as_array().unwrap() {
            let puts = r["messages"].as_array().unwrap().iter().any(|m| m == "put");
            let ingress = r["flows"]
                .as_array()
                .unwrap()
                .iter()
                .any(|f| f == "ingress");
            if puts && ingress {
                assert!(r["id"].as_str().unwrap().ends_with("-writes"), "{r}");
            }
        }
    }
}
