//! The training configuration's file form (`config.toml`, `--config`) and `--set`: every
//! preset survives a round trip through its TOML, every key can be set, and unknown keys,
//! wrongly typed values, malformed and random files get clear errors, never a panic.

use emerald_wgpu::trainer::{KEYS, PRESETS, TrainConfig};
use rand::{Rng, SeedableRng};

/// A value of the right type for `key`.
fn sample(key: &str) -> &'static str {
    match key {
        "preset" => "tiny",
        "env" => "crafter",
        "kernels" => "",
        "head_init" => "prefill",
        "wm.reward_prev" => "true",
        k if k.ends_with("lr")
            || [
                "agent.gamma",
                "agent.lambda",
                "agent.entropy",
                "agent.slow_reg",
                "agent.slow_rate",
                "agent.unimix",
                "wm.dropout",
                "wm.rec_scale",
                "wm.mask_scale",
            ]
            .contains(&k) =>
        {
            "0.125"
        }
        _ => "3",
    }
}

#[test]
fn every_preset_round_trips_through_its_toml() {
    for p in PRESETS {
        let mut c = TrainConfig::preset(p).expect("preset");
        let text = c.to_toml();
        let back = TrainConfig::from_toml(&text, "paper").expect("read back");
        assert_eq!(back, c, "{p}:\n{text}");
        // Values a preset does not use, odd decimals included, survive too.
        c.agent.actor_adam.lr = 3e-4;
        c.agent.gamma = 0.997;
        c.env = "atari:Breakout".into();
        c.kernels = "matmul.small=general".into();
        c.steps = 123_456_789;
        let text = c.to_toml();
        assert!(text.contains("actor_lr = 0.0003\n"), "{text}");
        assert_eq!(TrainConfig::from_toml(&text, "paper").expect("read"), c);
    }
}

#[test]
fn every_key_can_be_set_and_written() {
    let text = TrainConfig::preset("tiny").expect("tiny").to_toml();
    for key in KEYS {
        let mut c = TrainConfig::preset("small").expect("small");
        c.set(key, sample(key))
            .unwrap_or_else(|e| panic!("--set {key}={}: {e}", sample(key)));
        // Each key is in the written file, under its section.
        let (section, name) = key.split_once('.').unwrap_or(("", key));
        let header = format!("[{section}]");
        let at = if section.is_empty() {
            0
        } else {
            text.find(&header).unwrap_or_else(|| panic!("{header}"))
        };
        assert!(
            text[at..].contains(&format!("\n{name} = ")),
            "`{key}` missing from config.toml:\n{text}"
        );
    }
    let mut c = TrainConfig::preset("small").expect("small");
    c.set("agent.horizon", "7").expect("set");
    c.set("agent.wm_lr", "1e-3").expect("set");
    c.set("agent.gamma", "1")
        .expect("an integer where a number goes");
    c.set("env", "atari:Pong").expect("a bare word is a string");
    c.set("kernels", "\"matmul.small=general\"")
        .expect("quoted");
    assert_eq!(c.agent.horizon, 7);
    assert_eq!(c.agent.wm_adam.lr, 1e-3);
    assert_eq!(c.agent.gamma, 1.0);
    assert_eq!(c.env, "atari:Pong");
    assert_eq!(c.kernels, "matmul.small=general");
}

#[test]
fn bad_keys_and_values_name_the_problem() {
    let mut c = TrainConfig::preset("small").expect("small");
    for (key, value, want) in [
        (
            "nope",
            "1",
            "unknown configuration key `nope`; keys: preset (string), env (string), envs (integer)",
        ),
        ("agent.nope", "1", "unknown configuration key `agent.nope`"),
        (
            "steps",
            "many",
            "--set steps=many: invalid type: string \"many\", expected u64 (`steps` takes: integer)",
        ),
        (
            "agent.gamma",
            "high",
            "expected f32 (`agent.gamma` takes: number)",
        ),
        ("envs", "-3", "`envs` takes: integer"),
        (
            "env",
            "atari:Tetris2",
            "is not one of the 26 Atari 100k games",
        ),
        ("kernels", "matmul.small=nonsense", "kernels"),
        (
            "head_init",
            "random",
            "head_init `random`: choose one of zero, prefill",
        ),
    ] {
        let before = c.clone();
        let e = c.set(key, value).expect_err(key).to_string();
        assert!(e.contains(want), "--set {key}={value}: {e}");
        assert_eq!(c, before, "a refused --set {key}={value} changes nothing");
    }
    for (text, want) in [
        (
            "envs = \"four\"\n",
            "invalid type: string \"four\", expected usize",
        ),
        ("[agent]\nhorizn = 3\n", "unknown field `horizn`"),
        ("[agent]\nhorizn = 3\n", "keys: preset (string)"),
        ("envs = \n", "line 1"),
        ("[wm\nwidth = 3\n", "line 1"),
        ("steps = 1\nsteps = 2\n", "duplicate key"),
        ("preset = \"huge\"\n", "unknown preset `huge`"),
        ("[optics]\nzoom = 2\n", "unknown field `optics`"),
        ("agent = 3\n", "invalid type: integer `3`"),
        (
            "seed = 1.5\n",
            "invalid type: floating point `1.5`, expected u64",
        ),
    ] {
        let e = TrainConfig::from_toml(text, "small")
            .expect_err(text)
            .to_string();
        assert!(e.contains(want), "{text:?}: {e}");
        assert!(e.contains("configuration file:"), "{text:?}: {e}");
    }
}

/// Random text and random edits of a real config.toml: each reads or is refused with an
/// error, never a panic.
#[test]
fn random_and_mutated_files_never_panic() {
    let good = TrainConfig::preset("small").expect("small").to_toml();
    let alphabet = b"abcdefgz_.=[]\"'#\n 0123456789-+eE{},";
    let mut rng = rand::rngs::StdRng::seed_from_u64(16);
    let (mut ok, mut refused) = (0, 0);
    for i in 0..3_000 {
        let text: Vec<u8> = if i % 2 == 0 {
            let n = rng.random_range(0..200);
            (0..n)
                .map(|_| alphabet[rng.random_range(0..alphabet.len())])
                .collect()
        } else {
            let mut b = good.clone().into_bytes();
            for _ in 0..rng.random_range(1..4) {
                let at = rng.random_range(0..b.len());
                match rng.random_range(0..3) {
                    0 => b[at] = alphabet[rng.random_range(0..alphabet.len())],
                    1 => {
                        b.remove(at);
                    }
                    _ => b.insert(at, alphabet[rng.random_range(0..alphabet.len())]),
                }
            }
            b
        };
        let text = String::from_utf8_lossy(&text).into_owned();
        match std::panic::catch_unwind(|| TrainConfig::from_toml(&text, "small")) {
            Err(_) => panic!("from_toml panicked on {text:?}"),
            Ok(Ok(c)) => {
                // What reads must also write back to the same configuration.
                let again = TrainConfig::from_toml(&c.to_toml(), "small").expect("rewrite");
                assert_eq!(again, c, "{text:?}");
                ok += 1;
            }
            Ok(Err(e)) => {
                assert!(e.to_string().contains("configuration file:"), "{e}");
                refused += 1;
            }
        }
    }
    eprintln!("{ok} read, {refused} refused");
    assert!(ok > 0 && refused > 0, "{ok} read, {refused} refused");
}
