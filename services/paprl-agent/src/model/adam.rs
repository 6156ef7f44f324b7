//! Adam, written out because candle-nn's `AdamW` keeps its moments private and a checkpoint must
//! carry them; its optional decoupled weight decay is AdamW's (Loshchilov & Hutter).

use candle_core::{Device, Tensor, Var};

use super::{Result, tensor_to_vec};

/// Adam (β₁ 0.9, β₂ 0.999, ε 1e-8) over a fixed, ordered list of variables.
pub(crate) struct Adam {
    pub(crate) lr: f64,
    /// Decoupled weight decay λ; 0 is plain Adam (and skips the multiply, so its bits are
    /// exactly those of the code before λ existed).
    pub(crate) weight_decay: f64,
    pub(crate) t: u64,
    /// First and second moments, one per variable, in the variable's row-major order.
    pub(crate) m: Vec<Vec<f32>>,
    pub(crate) v: Vec<Vec<f32>>,
}

impl Adam {
    pub(crate) const B1: f64 = 0.9;
    pub(crate) const B2: f64 = 0.999;
    pub(crate) const EPS: f64 = 1e-8;

    pub(crate) fn new(vars: &[Var], lr: f64) -> Self {
        let zeros = |v: &Var| vec![0f32; v.as_tensor().elem_count()];
        Adam { lr, weight_decay: 0.0, t: 0, m: vars.iter().map(zeros).collect(), v: vars.iter().map(zeros).collect() }
    }

    /// One step, in one pass over each variable. It computes the bits that this update written
    /// as candle tensor arithmetic computed before (the committed results depend on them, and
    /// a test keeps that form to compare against): candle's `tensor * s` is `x·f32(s) + 0`,
    /// `tensor / s` is `x·f32(1/s) + 0`, `tensor + s` is `x·1 + f32(s)`, each per element in
    /// f32, so each appears here spelled out, `+ 0.0` included (it turns −0 into +0). As
    /// tensors, the step built a dozen temporaries per variable, most of the optimiser's time.
    #[cfg(test)]
    pub(crate) fn step(&mut self, vars: &[Var], grads: &candle_core::backprop::GradStore) -> Result<()> {
        let grads: Vec<Option<Vec<f32>>> =
            vars.iter().map(|v| grads.get(v.as_tensor()).map(tensor_to_vec).transpose()).collect::<Result<_>>()?;
        self.apply(vars, &grads)
    }

    /// One step with each variable's gradient as plain values (row-major, `None` for a
    /// variable without one), as `Mlp::gradients` computes them; `step` (the tests' autograd
    /// form) reads them out of candle's gradient store first.
    pub(crate) fn apply(&mut self, vars: &[Var], grads: &[Option<Vec<f32>>]) -> Result<()> {
        self.t += 1;
        let bc1 = 1.0 - Self::B1.powi(self.t as i32);
        let bc2 = 1.0 - Self::B2.powi(self.t as i32);
        let (b1, c1, b2, c2) = (Self::B1 as f32, (1.0 - Self::B1) as f32, Self::B2 as f32, (1.0 - Self::B2) as f32);
        let (inv1, inv2, eps, lr) = ((1.0 / bc1) as f32, (1.0 / bc2) as f32, Self::EPS as f32, self.lr as f32);
        let keep = (self.weight_decay > 0.0).then_some((1.0 - self.lr * self.weight_decay) as f32);
        for (i, var) in vars.iter().enumerate() {
            let Some(Some(g)) = grads.get(i) else { continue };
            let mut theta = tensor_to_vec(var.as_tensor())?;
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            if g.len() != theta.len() || m.len() != theta.len() || v.len() != theta.len() {
                return Err(candle_core::Error::Msg(format!(
                    "Adam: variable {i} has {} values, its gradient {}, its moments {} and {}",
                    theta.len(),
                    g.len(),
                    m.len(),
                    v.len()
                )));
            }
            for k in 0..theta.len() {
                let gk = g[k];
                let mk = (m[k] * b1 + 0.0) + (gk * c1 + 0.0);
                let vk = (v[k] * b2 + 0.0) + ((gk * gk) * c2 + 0.0);
                let update = (mk * inv1 + 0.0) / ((vk * inv2 + 0.0).sqrt() * 1.0 + eps);
                let th = match keep {
                    Some(d) => theta[k] * d + 0.0,
                    None => theta[k],
                };
                theta[k] = th - (update * lr + 0.0);
                (m[k], v[k]) = (mk, vk);
            }
            var.set(&Tensor::from_vec(theta, var.as_tensor().shape(), &Device::Cpu)?)?;
        }
        Ok(())
    }
}
