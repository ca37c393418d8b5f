//! Adam with its state in plain tensors, so a checkpoint can hold it (candle's AdamW keeps its
//! moments private).

use candle_core::{Result, Tensor, Var};

#[derive(Debug, Clone)]
pub struct Adam {
    pub params: Vec<(String, Var)>,
    pub first_moment: Vec<Tensor>,
    pub second_moment: Vec<Tensor>,
    pub step: u64,
    pub betas: [f64; 2],
    pub eps: f64,
}

impl Adam {
    pub fn new(params: Vec<(String, Var)>, betas: [f64; 2], eps: f64) -> Result<Self> {
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let first_moment = params
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<Result<_>>()?;
        let second_moment = params
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<Result<_>>()?;
        Ok(Self {
            params,
            first_moment,
            second_moment,
            step: 0,
            betas,
            eps,
        })
    }

    /// One step with gradients `grads` (in `params` order), already clipped.
    pub fn step(&mut self, grads: &[Tensor], lr: f64) -> Result<()> {
        self.step_per_parameter(grads, |_| lr)
    }

    /// One step where each parameter's learning rate comes from its name.
    pub fn step_per_parameter(
        &mut self,
        grads: &[Tensor],
        lr_of: impl Fn(&str) -> f64,
    ) -> Result<()> {
        self.step += 1;
        let [b1, b2] = self.betas;
        let c1 = 1.0 - b1.powi(self.step as i32);
        let c2 = 1.0 - b2.powi(self.step as i32);
        for (k, ((name, p), g)) in self.params.iter().zip(grads).enumerate() {
            let lr = lr_of(name);
            let m = ((&self.first_moment[k] * b1)? + (g * (1.0 - b1))?)?;
            let v = ((&self.second_moment[k] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let update = ((&m / c1)? / ((&v / c2)?.sqrt()? + self.eps)?)?;
            p.set(&(p.as_tensor() - (update * lr)?)?)?;
            self.first_moment[k] = m;
            self.second_moment[k] = v;
        }
        Ok(())
    }
}
