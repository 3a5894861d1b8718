//! Helpers shared by the model tests: fixtures, tensor comparisons and gradient checks.
#![allow(dead_code)] // each test file uses some

use candle_core::{DType, Device, Tensor, Var};
use serde_json::Value;

pub fn values(t: &Tensor) -> Vec<f64> {
    t.flatten_all().expect("flat").to_dtype(DType::F64).expect("f64").to_vec1().expect("vec")
}

pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    values(a).iter().zip(values(b)).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// Backprop against central differences for up to `per_var` elements of each variable
/// (`usize::MAX`: every element).
pub fn check_gradients(vars: &[(String, Var)], per_var: usize, loss: impl Fn() -> Tensor) {
    let grads = loss().backward().expect("backward");
    let eps = 1e-6;
    for (name, var) in vars {
        let Some(grad) = grads.get(var) else { continue };
        let analytic = values(grad);
        let base = values(var.as_tensor());
        let step = (base.len() / per_var).max(1);
        for i in (0..base.len()).step_by(step).take(per_var) {
            let at = |delta: f64| {
                let mut v = base.clone();
                v[i] += delta;
                var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu).expect("t")).expect("set");
                loss().to_scalar::<f64>().expect("scalar")
            };
            let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
            assert!(
                (numeric - analytic[i]).abs() < 1e-5 * (1.0 + numeric.abs()),
                "{name}[{i}]: backprop {}, finite differences {numeric}",
                analytic[i]
            );
        }
        var.set(&Tensor::from_vec(base, var.shape(), &Device::Cpu).expect("t")).expect("reset");
    }
}

/// A fixture of tests/fixtures (written by make_fixtures.py).
pub fn fixture(name: &str) -> Value {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name);
    serde_json::from_str(&std::fs::read_to_string(&path).expect("fixture")).expect("json")
}

/// A nested JSON array as a tensor.
pub fn tensor(v: &Value, dtype: DType) -> Tensor {
    fn walk(v: &Value, shape: &mut Vec<usize>, out: &mut Vec<f64>, depth: usize) {
        match v {
            Value::Array(items) => {
                if shape.len() == depth {
                    shape.push(items.len());
                }
                for item in items {
                    walk(item, shape, out, depth + 1);
                }
            }
            other => out.push(other.as_f64().expect("a number")),
        }
    }
    let (mut shape, mut values) = (Vec::new(), Vec::new());
    walk(v, &mut shape, &mut values, 0);
    Tensor::from_vec(values, shape, &Device::Cpu).expect("tensor").to_dtype(dtype).expect("dtype")
}
