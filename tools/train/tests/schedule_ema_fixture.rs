//! The learning-rate schedule and the weight EMA against diffusers' own (fixture made by
//! tools/reference/train_schedule_reference.py).

use candle_core::{Device, Tensor, Var};
use serde_json::Value;
use train::ema::{Ema, EmaDecay};
use train::schedule::CosineWithWarmup;

fn fixture() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../reference/fixtures/train/schedule_ema.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("the fixture")).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn the_rate_of_every_step_is_diffusers() {
    let f = &fixture()["schedule"];
    let s = CosineWithWarmup {
        base_lr: f["base_lr"].as_f64().unwrap(),
        warmup_steps: f["warmup_steps"].as_u64().unwrap(),
        total_steps: f["total_steps"].as_u64().unwrap(),
    };
    for (step, want) in floats(&f["lr"]).into_iter().enumerate() {
        let got = s.lr(step as u64);
        assert!(
            (got - want).abs() <= 1e-12 * want.abs().max(1e-9),
            "step {step}: {got} vs {want}"
        );
    }
    // The first step runs at rate 0 (LambdaLR's lambda(0) of a warm-up).
    assert_eq!(s.lr(0), 0.0);
}

#[test]
fn the_ema_decays_and_averages_as_diffusers() {
    let f = &fixture()["ema"];
    let d = EmaDecay::DIFFUSION_POLICY;
    for (i, want) in floats(&f["decay"]).into_iter().enumerate() {
        assert!(
            (d.at(i as u64 + 1) - want).abs() < 1e-12,
            "update {}: {} vs {want}",
            i + 1,
            d.at(i as u64 + 1)
        );
    }
    let at = &f["decay_at"];
    for (n, want) in floats(&at["updates"]).into_iter().zip(floats(&at["decay"])) {
        assert!((d.at(n as u64) - want).abs() < 1e-12, "update {n}");
    }
    let dev = Device::Cpu;
    let param = Var::from_tensor(&Tensor::new(&[1.0f32, -2.0, 0.5], &dev).unwrap()).unwrap();
    let mut ema = Ema::new(d, std::slice::from_ref(&param)).unwrap();
    let mut worst = 0.0f64;
    for (values, shadow) in f["params"]
        .as_array()
        .unwrap()
        .iter()
        .zip(f["shadow"].as_array().unwrap())
    {
        let v: Vec<f32> = floats(values).into_iter().map(|x| x as f32).collect();
        param
            .set(&Tensor::new(v.as_slice(), &dev).unwrap())
            .unwrap();
        ema.update(std::slice::from_ref(&param)).unwrap();
        let got: Vec<f32> = ema.shadow[0].to_vec1().unwrap();
        for (g, w) in got.iter().zip(floats(shadow)) {
            worst = worst.max((*g as f64 - w).abs());
        }
    }
    assert!(worst < 1e-6, "averaged weights off by {worst:e}");
}
