//! Real zenoh sessions over TCP loopback (127.0.0.1 only, multicast off): a state batch through
//! a cell key, liveliness tokens, the mission queryable, and session errors. Every test is bounded
//! by `tokio::time::timeout`.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use tokio::time::timeout;
use wire::{
    free_tcp_port, DroneStateMsg, Keys, MissionMsg, Role, SessionOptions, StateBatchMsg, WireError,
    WireMsg,
};
use zenoh::sample::SampleKind;

const LIMIT: Duration = Duration::from_secs(30);

/// A listening session A and a session B connected to it.
async fn pair() -> (zenoh::Session, zenoh::Session) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port());
    let a = SessionOptions::listening(&endpoint).open().await.unwrap();
    let b = SessionOptions::connecting(&endpoint).open().await.unwrap();
    (a, b)
}

fn batch() -> StateBatchMsg {
    StateBatchMsg {
        episode: 2,
        tick: 1234,
        time_s: 24.68,
        cell: (-3, 4),
        states: (0..3)
            .map(|id| DroneStateMsg {
                id,
                flying: true,
                position_enu_m: [-50.0 + f64::from(id), 85.0, 12.0],
                velocity_enu_m_s: [1.0, -0.5, 0.25],
                attitude_wxyz: [1.0, 0.0, 0.0, 0.0],
                angular_velocity_flu_rad_s: [0.0, 0.1, -0.1],
                stamp_s: 1_767_225_600.5,
            })
            .collect(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_batch_over_loopback() {
    timeout(LIMIT, async {
        let keys = Keys::new("starling", "loopback-test").unwrap();
        let (a, b) = pair().await;
        let msg = batch();
        let key = keys.cell_state(msg.cell.0, msg.cell.1);

        let sub = b.declare_subscriber(&key).await.unwrap();
        let publisher = a
            .declare_publisher(&key)
            .encoding(wire::encoding())
            .await
            .unwrap();
        // Wait until A knows B's subscriber: a sample published before that is lost.
        let listener = publisher.matching_listener().await.unwrap();
        if !publisher.matching_status().await.unwrap().matching() {
            while !listener.recv_async().await.unwrap().matching() {}
        }
        publisher.put(msg.to_bytes()).await.unwrap();

        let sample = sub.recv_async().await.unwrap();
        assert_eq!(sample.key_expr().as_str(), key);
        assert!(wire::is_wire_encoding(sample.encoding()));
        assert_eq!(keys.parse_cell(sample.key_expr().as_str()), Some(msg.cell));
        let got = StateBatchMsg::decode(&sample.payload().to_bytes()).unwrap();
        assert_eq!(got, msg);

        drop(publisher);
        a.close().await.unwrap();
        b.close().await.unwrap();
    })
    .await
    .expect("test timed out");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn liveliness_tokens_come_and_go() {
    timeout(LIMIT, async {
        let keys = Keys::new("starling", "alive-test").unwrap();
        let (a, b) = pair().await;
        let token = a
            .liveliness()
            .declare_token(keys.alive(Role::Agent, 5))
            .await
            .unwrap();
        let sub = b
            .liveliness()
            .declare_subscriber(keys.alive_all(Role::Agent))
            .history(true)
            .await
            .unwrap();
        let up = sub.recv_async().await.unwrap();
        assert_eq!(up.kind(), SampleKind::Put);
        assert_eq!(
            keys.parse_alive(up.key_expr().as_str()),
            Some((Role::Agent, 5))
        );
        token.undeclare().await.unwrap();
        let down = sub.recv_async().await.unwrap();
        assert_eq!(down.kind(), SampleKind::Delete);
        assert_eq!(
            keys.parse_alive(down.key_expr().as_str()),
            Some((Role::Agent, 5))
        );
        a.close().await.unwrap();
        b.close().await.unwrap();
    })
    .await
    .expect("test timed out");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mission_queryable() {
    timeout(LIMIT, async {
        let keys = Keys::new("starling", "mission-test").unwrap();
        let (a, b) = pair().await;
        let mission = MissionMsg {
            episode: 1,
            episode_seed: 0xDEAD_BEEF,
            agents: 8,
            control_hz: 50,
            lockstep: true,
            scenario_toml: "[corridor]\nlength_m = 200.0\n".into(),
            airframe_toml: "mass_kg = 1.5\n".into(),
        };
        let queryable = a.declare_queryable(keys.mission()).await.unwrap();
        let payload = mission.to_bytes();
        let server = tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                query
                    .reply(query.key_expr().clone(), payload.clone())
                    .encoding(wire::encoding())
                    .await
                    .unwrap();
            }
        });
        // The queryable may not have reached B yet: ask again until it answers.
        let got = loop {
            let replies = b
                .get(keys.mission())
                .timeout(Duration::from_secs(2))
                .await
                .unwrap();
            if let Ok(reply) = replies.recv_async().await {
                let sample = reply.into_result().unwrap();
                assert!(wire::is_wire_encoding(sample.encoding()));
                break MissionMsg::decode(&sample.payload().to_bytes()).unwrap();
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert_eq!(got, mission);
        a.close().await.unwrap();
        b.close().await.unwrap();
        server.abort();
    })
    .await
    .expect("test timed out");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listening_on_a_busy_port_is_an_open_error() {
    timeout(LIMIT, async {
        let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port());
        let a = SessionOptions::listening(&endpoint).open().await.unwrap();
        let err = SessionOptions::listening(&endpoint)
            .open()
            .await
            .unwrap_err();
        assert!(matches!(err, WireError::Open { .. }), "{err}");
        assert!(err.to_string().contains(&endpoint), "{err}");
        a.close().await.unwrap();
    })
    .await
    .expect("test timed out");
}

#[test]
fn config_file_is_the_base_and_flags_override() {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
    let path = dir.join("wire_session_test_zenoh.json5");
    std::fs::write(
        &path,
        r#"{
          // a comment, as JSON5 allows
          mode: "router",
          listen: { endpoints: ["tcp/127.0.0.1:17447"] },
          connect: { endpoints: ["tcp/127.0.0.1:17448"] },
          scouting: { multicast: { enabled: true } },
        }"#,
    )
    .unwrap();

    // No flags: the file's endpoints and scouting stay; the mode comes from the options.
    let opts = SessionOptions {
        config_file: Some(path.clone()),
        ..SessionOptions::default()
    };
    let c = opts.to_config().unwrap();
    assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
    assert_eq!(
        c.get_json("listen/endpoints").unwrap(),
        r#"["tcp/127.0.0.1:17447"]"#
    );
    assert_eq!(
        c.get_json("connect/endpoints").unwrap(),
        r#"["tcp/127.0.0.1:17448"]"#
    );
    assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "true");

    // Explicit connect replaces the file's; listen (empty) keeps the file's.
    let opts = SessionOptions {
        mode: wire::Mode::Router,
        connect: vec!["tcp/127.0.0.1:17449".into()],
        config_file: Some(path.clone()),
        ..SessionOptions::default()
    };
    let c = opts.to_config().unwrap();
    assert_eq!(c.get_json("mode").unwrap(), "\"router\"");
    assert_eq!(
        c.get_json("listen/endpoints").unwrap(),
        r#"["tcp/127.0.0.1:17447"]"#
    );
    assert_eq!(
        c.get_json("connect/endpoints").unwrap(),
        r#"["tcp/127.0.0.1:17449"]"#
    );

    // A broken file names itself.
    let broken = dir.join("wire_session_test_broken.json5");
    std::fs::write(&broken, "{ mode: ").unwrap();
    let err = SessionOptions {
        config_file: Some(broken.clone()),
        ..SessionOptions::default()
    }
    .to_config()
    .unwrap_err();
    assert!(matches!(err, WireError::ConfigFile { .. }));
    assert!(
        err.to_string().contains(&broken.display().to_string()),
        "{err}"
    );
}
