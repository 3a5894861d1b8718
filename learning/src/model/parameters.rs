//! A model's weights: named variables created from a seed, saved and loaded as safetensors.
//!
//! Why not candle's `VarMap`: it initialises from an unseeded thread RNG (so two runs with the same
//! seed would differ) and keeps its variables in a `HashMap` (so their order changes from run to
//! run). Here variables are drawn from a ChaCha stream in the order the model asks for them, and
//! listed sorted by name.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, Normal, Uniform};

#[derive(Debug)]
struct Store {
    vars: BTreeMap<String, Var>,
    rng: ChaCha8Rng,
}

/// The variables of one model.
#[derive(Clone, Debug)]
pub struct Parameters {
    store: Arc<Mutex<Store>>,
    dtype: DType,
    device: Device,
}

fn lock(store: &Mutex<Store>) -> MutexGuard<'_, Store> {
    // A panic while holding the lock leaves the map whole (every insert is one call).
    store.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Parameters {
    /// An empty set whose variables will be drawn from `seed`.
    pub fn seeded(seed: u64, dtype: DType, device: &Device) -> Self {
        let store = Store { vars: BTreeMap::new(), rng: ChaCha8Rng::seed_from_u64(seed) };
        Self { store: Arc::new(Mutex::new(store)), dtype, device: device.clone() }
    }

    /// The builder a model takes its weights from (creating them on first use).
    pub fn var_builder(&self) -> VarBuilder<'static> {
        let backend: Box<dyn SimpleBackend> = Box::new(self.clone());
        VarBuilder::from_backend(backend, self.dtype, self.device.clone())
    }

    /// Every variable, sorted by name.
    pub fn vars(&self) -> Vec<(String, Var)> {
        lock(&self.store).vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    }

    /// Scalars over all variables.
    pub fn count(&self) -> usize {
        lock(&self.store).vars.values().map(|v| v.elem_count()).sum()
    }

    /// Writes every variable to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let tensors: std::collections::HashMap<String, Tensor> =
            lock(&self.store).vars.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect();
        candle_core::safetensors::save(&tensors, path)
    }

    /// Sets every variable from a safetensors file, which must hold exactly these names with
    /// these shapes.
    pub fn load(&self, path: &Path) -> Result<()> {
        let mut loaded = candle_core::safetensors::load(path, &self.device)?;
        let store = lock(&self.store);
        for (name, var) in &store.vars {
            let Some(value) = loaded.remove(name) else { candle_core::bail!("{}: no tensor {name}", path.display()) };
            if value.shape() != var.shape() {
                candle_core::bail!(
                    "{}: {name} is {:?}, the model needs {:?}",
                    path.display(),
                    value.shape(),
                    var.shape()
                )
            }
            var.set(&value.to_dtype(self.dtype)?)?;
        }
        if let Some(extra) = loaded.keys().next() {
            candle_core::bail!("{}: {extra} is not a weight of this model", path.display())
        }
        Ok(())
    }
}

/// Draws `init`'s values for `shape` from `rng` (the same rules as candle's `Init::var`).
fn draw(init: Init, shape: &Shape, rng: &mut ChaCha8Rng) -> Result<Vec<f64>> {
    let n = shape.elem_count();
    let uniform = |lo: f64, up: f64, rng: &mut ChaCha8Rng| -> Result<Vec<f64>> {
        let d = Uniform::new(lo, up).map_err(candle_core::Error::wrap)?;
        Ok((0..n).map(|_| d.sample(rng)).collect())
    };
    let normal = |mean: f64, std: f64, rng: &mut ChaCha8Rng| -> Result<Vec<f64>> {
        let d = Normal::new(mean, std).map_err(candle_core::Error::wrap)?;
        Ok((0..n).map(|_| d.sample(rng)).collect())
    };
    match init {
        Init::Const(c) => Ok(vec![c; n]),
        Init::Uniform { lo, up } => uniform(lo, up, rng),
        Init::Randn { mean, stdev } => normal(mean, stdev, rng),
        Init::Kaiming { dist, fan, non_linearity } => {
            let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
            match dist {
                candle_nn::init::NormalOrUniform::Uniform => uniform(-(3f64.sqrt()) * std, 3f64.sqrt() * std, rng),
                candle_nn::init::NormalOrUniform::Normal => normal(0.0, std, rng),
            }
        }
    }
}

impl SimpleBackend for Parameters {
    fn get(&self, shape: Shape, name: &str, init: Init, dtype: DType, device: &Device) -> Result<Tensor> {
        let mut store = lock(&self.store);
        if let Some(var) = store.vars.get(name) {
            if var.shape() != &shape {
                candle_core::bail!("{name} is {:?}, asked for {shape:?}", var.shape())
            }
            return Ok(var.as_tensor().clone());
        }
        let values = draw(init, &shape, &mut store.rng)?;
        let var = Var::from_tensor(&Tensor::from_vec(values, shape, device)?.to_dtype(dtype)?)?;
        let tensor = var.as_tensor().clone();
        store.vars.insert(name.to_owned(), var);
        Ok(tensor)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _device: &Device) -> Result<Tensor> {
        lock(&self.store)
            .vars
            .get(name)
            .map(|v| v.as_tensor().clone())
            .ok_or_else(|| candle_core::Error::Msg(format!("no variable {name}")))
    }

    fn contains_tensor(&self, name: &str) -> bool {
        lock(&self.store).vars.contains_key(name)
    }
}
