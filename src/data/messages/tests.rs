//! Unit tests of the message encodings.

use super::*;

#[test]
fn json_numbers_round_trip_bit_for_bit() {
    let tricky = vec![
        0.1 + 0.2,
        -0.0,
        5e-324,
        f64::MIN_POSITIVE,
        f64::MAX,
        -f64::MAX,
        1.0 / 3.0,
        std::f64::consts::PI * 1e-300,
        123_456_789.123_456_78,
    ];
    let text = serde_json::to_string(&tricky).unwrap();
    let back: Vec<f64> = serde_json::from_str(&text).unwrap();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&tricky), bits(&back), "{text}");
}

#[test]
fn schemas_require_every_field_of_their_messages() {
    let spec = crate::env::lqg::Lqg::new(Default::default());
    let info = RecordingInfo::new(
        crate::env::Env::spec(&spec),
        crate::env::noise::NoiseConfig::none(),
        "test",
        "0",
        0,
    );
    let state = SimState {
        time: 0.0,
        qpos: vec![1.0],
        qvel: vec![2.0],
        act: vec![],
        ctrl: vec![0.0],
        qacc_warmstart: vec![0.0],
    };
    let step = StepRecord {
        t: 0,
        obs: vec![1.0, 2.0],
        action: vec![0.5],
        expert_action: vec![0.25],
        noise: vec![0.25],
        reward: Reward::default(),
        terminated: false,
        truncated: true,
        state: Some(state.clone()),
    };
    let episode = Episode {
        index: 0,
        env_seed: 1,
        noise_seed: 2,
        steps: vec![step.clone()],
        summary: EpisodeSummary::default(),
        final_obs: Some(vec![1.5, 2.5]),
    };
    let messages = [
        serde_json::to_value(StepMessage::new(0, &step)).unwrap(),
        serde_json::to_value(StateMessage::new(0, 0, &state)).unwrap(),
        serde_json::to_value(EpisodeMessage::new(&episode)).unwrap(),
    ];
    for ((topic, _, schema), message) in schemas(&info).iter().zip(&messages) {
        let required: Vec<&str> = schema["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        let fields: Vec<&str> = message
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        let mut sorted = required.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, fields, "{topic}");
    }
    assert_eq!(schemas(&info)[0].2["properties"]["obs"]["maxItems"], 2);
}
