#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! The shipped Foxglove layout (`docs/foxglove-layout.json`) names only what the bridge
//! serves: every plotted path is a topic the bridge advertises and a field of that topic's
//! schema, every panel of the tree is configured, and the 3D panel shows the arm's scene in
//! the bridge's world frame.

use std::collections::BTreeSet;
use std::path::Path;

use arm_bridge::outlet::{SCENE_TOPIC, TF_TOPIC};
use arm_bridge::scene::WORLD;
use arm_record::messages::{schema_of, CommandMsg, EstimateMsg, EventMsg, SensorMsg};
use serde_json::Value;

fn layout() -> Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/foxglove-layout.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The fields of the JSON schema the bridge advertises on `topic`.
fn fields(topic: &str) -> BTreeSet<String> {
    let schema = match topic {
        "/arm/sensor" => schema_of::<SensorMsg>(),
        "/arm/estimate" => schema_of::<EstimateMsg>(),
        "/arm/command" => schema_of::<CommandMsg>(),
        "/arm/events" => schema_of::<EventMsg>(),
        other => panic!("the layout plots {other}, which the bridge does not serve as JSON"),
    };
    let s: Value = serde_json::from_slice(&schema).unwrap();
    s["properties"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect()
}

/// Panel ids of the layout tree.
fn leaves(node: &Value, out: &mut Vec<String>) {
    match node {
        Value::String(id) => out.push(id.clone()),
        Value::Object(o) => {
            leaves(&o["first"], out);
            leaves(&o["second"], out);
        }
        other => panic!("not a layout node: {other}"),
    }
}

#[test]
fn every_plotted_path_is_a_field_the_bridge_serves() {
    let l = layout();
    let mut plotted = 0;
    for (id, cfg) in l["configById"].as_object().unwrap() {
        for p in cfg["paths"].as_array().into_iter().flatten() {
            let path = p["value"].as_str().unwrap();
            let (topic, rest) = path.split_once('.').unwrap();
            let field = rest.split('[').next().unwrap();
            assert!(
                fields(topic).contains(field),
                "{id}: {path}: no field {field} on {topic}"
            );
            if let Some(i) = rest.split('[').nth(1) {
                // The paper's two links: indices 0 and 1.
                let i: usize = i.trim_end_matches(']').parse().unwrap();
                assert!(i < 2, "{id}: {path}");
            }
            plotted += 1;
        }
        if let Some(t) = cfg["topicPath"].as_str() {
            fields(t);
        }
    }
    assert!(plotted >= 8, "{plotted} paths");
}

#[test]
fn the_tree_names_configured_panels_and_the_3d_view_shows_the_arm() {
    let l = layout();
    let mut ids = Vec::new();
    leaves(&l["layout"], &mut ids);
    let configured: BTreeSet<&String> = l["configById"].as_object().unwrap().keys().collect();
    assert_eq!(ids.iter().collect::<BTreeSet<_>>(), configured);
    let view = &l["configById"]["3D!arm"];
    assert_eq!(view["followTf"], WORLD);
    assert_eq!(view["topics"][SCENE_TOPIC]["visible"], true);
    assert!(TF_TOPIC.starts_with('/'));
}
