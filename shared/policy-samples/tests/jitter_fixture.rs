//! The colour jitter against torchvision's own adjustments (fixture made by
//! tools/reference/augment_reference.py): each alone, and all four in two orders.

use policy_samples::augment::{
    Adjustment, JitterDraw, adjust_brightness, adjust_contrast, adjust_hue, adjust_saturation,
};
use serde_json::Value;

fn fixture() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tools/reference/fixtures/augment/jitter.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("the fixture")).unwrap()
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn every_adjustment_equals_torchvisions() {
    let f = fixture();
    let pixels = (f["height"].as_u64().unwrap() * f["width"].as_u64().unwrap()) as usize;
    let image = floats(&f["image"]);
    let factor = |k: &str| f["factors"][k].as_f64().unwrap() as f32;
    let mut worst = 0.0f32;
    for case in f["cases"].as_array().unwrap() {
        let order: Vec<&str> = case["order"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_str().unwrap())
            .collect();
        let mut ours = image.clone();
        for name in &order {
            match *name {
                "brightness" => adjust_brightness(&mut ours, factor("brightness")),
                "contrast" => adjust_contrast(&mut ours, pixels, factor("contrast")),
                "saturation" => adjust_saturation(&mut ours, pixels, factor("saturation")),
                "hue" => adjust_hue(&mut ours, pixels, factor("hue")),
                other => panic!("unknown adjustment {other}"),
            }
        }
        let want = floats(&case["output"]);
        let err = ours
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(err < 1e-5, "{order:?}: max abs error {err:e}");
        worst = worst.max(err);
        if order.len() == 4 {
            // The same through a draw, as the trainer applies it.
            let pick = |n: &str| match n {
                "brightness" => Adjustment::Brightness,
                "contrast" => Adjustment::Contrast,
                "saturation" => Adjustment::Saturation,
                _ => Adjustment::Hue,
            };
            let draw = JitterDraw {
                order: [
                    pick(order[0]),
                    pick(order[1]),
                    pick(order[2]),
                    pick(order[3]),
                ],
                brightness: factor("brightness"),
                contrast: factor("contrast"),
                saturation: factor("saturation"),
                hue: factor("hue"),
            };
            let mut drawn = image.clone();
            draw.apply(&mut drawn, pixels);
            assert_eq!(drawn, ours);
        }
    }
    eprintln!("colour jitter: worst abs error against torchvision {worst:e}");
}
