use causil::data::{Recorder, Recording, RecordingInfo};
use causil::env::lqg::{Lqg, LqgConfig, LqgExpert};
use causil::env::Env;
use causil::noise::NoiseConfig;
use causil::record::{record, RecordConfig};
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
#[test]
fn dbg() {
    let dir = tempfile::tempdir().unwrap();
    let mut env = Lqg::new(LqgConfig {
        max_steps: 12,
        ..LqgConfig::default()
    });
    let expert = LqgExpert::new(&LqgConfig::default());
    let path = dir.path().join("s.mcap");
    let config = RecordConfig {
        episodes: 2,
        noise: NoiseConfig::none(),
        seed: 0,
    };
    let mut rec = Recorder::create(
        &path,
        RecordingInfo::new(env.spec(), config.noise, "x", "y", 0),
        false,
    )
    .unwrap();
    record(
        &mut env,
        &expert,
        &config,
        &mut rec,
        &AtomicBool::new(false),
        &|_, _| {},
    )
    .unwrap();
    rec.finish().unwrap();
    let good = std::fs::read(&path).unwrap();
    println!("len {}", good.len());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut kinds: BTreeMap<String, usize> = BTreeMap::new();
    let p2 = dir.path().join("d.mcap");
    for _ in 0..3000 {
        let mut b = good.clone();
        let at = rng.gen_range(0..b.len());
        b[at] ^= rng.gen_range(1..=255u8);
        std::fs::write(&p2, &b).unwrap();
        let k = match Recording::open(&p2) {
            Ok(_) => "OK".to_string(),
            Err(e) => {
                let s = e.to_string();
                let s = s.split(": ").skip(1).collect::<Vec<_>>().join(": ");
                s.chars().take(60).collect()
            }
        };
        *kinds.entry(k).or_default() += 1;
    }
    for (k, n) in kinds {
        println!("{n:5} {k}");
    }
}
