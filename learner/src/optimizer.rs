//! Adam over one flat buffer of every parameter, with its moments in plain host vectors so a
//! checkpoint can hold them (candle's AdamW keeps its moments private).
//!
//! One pass over a contiguous buffer instead of ~10 tensor ops per parameter tensor: on a
//! 2-core CPU the per-op passes and allocations cost more than the arithmetic.

use candle_core::{Device, Result, Tensor, Var};

/// Where one named parameter lies in the flat buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub name: String,
    pub offset: usize,
    pub dims: Vec<usize>,
}

impl Segment {
    pub fn len(&self) -> usize {
        self.dims.iter().product()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// The flat layout of a list of named parameters, in their order.
pub fn segments(params: &[(String, Var)]) -> Vec<Segment> {
    let mut offset = 0;
    params
        .iter()
        .map(|(name, v)| {
            let s = Segment {
                name: name.clone(),
                offset,
                dims: v.as_tensor().dims().to_vec(),
            };
            offset += s.len();
            s
        })
        .collect()
}

/// Every parameter's values, concatenated in `params` order.
pub fn flatten(params: &[(String, Var)]) -> Result<Vec<f32>> {
    let mut out = Vec::new();
    for (_, v) in params {
        out.extend(v.as_tensor().flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(out)
}

/// Writes a flat buffer back into the parameters it was flattened from.
pub fn unflatten_into(params: &[(String, Var)], flat: &[f32]) -> Result<()> {
    for ((_, v), s) in params.iter().zip(segments(params)) {
        let dev = v.as_tensor().device().clone();
        v.set(&Tensor::from_slice(
            &flat[s.range()],
            s.dims.as_slice(),
            &dev,
        )?)?;
    }
    Ok(())
}

#[derive(Debug, Clone)]
pub struct Adam {
    pub params: Vec<(String, Var)>,
    pub segments: Vec<Segment>,
    pub first_moment: Vec<f32>,
    pub second_moment: Vec<f32>,
    pub step: u64,
    pub betas: [f64; 2],
    pub eps: f64,
}

impl Adam {
    pub fn new(params: Vec<(String, Var)>, betas: [f64; 2], eps: f64) -> Result<Self> {
        let segments = segments(&params);
        let n = segments.last().map(|s| s.offset + s.len()).unwrap_or(0);
        Ok(Self {
            params,
            segments,
            first_moment: vec![0.0; n],
            second_moment: vec![0.0; n],
            step: 0,
            betas,
            eps,
        })
    }

    /// One step on the flat parameter buffer `params` with gradients `grads` × `grad_scale`
    /// (the global-norm clip), each parameter at the rate its name gets from `lr_of`.
    pub fn step_flat(
        &mut self,
        params: &mut [f32],
        grads: &[f32],
        grad_scale: f64,
        lr_of: impl Fn(&str) -> f64,
    ) {
        self.step += 1;
        let [b1, b2] = self.betas;
        let c1 = 1.0 - b1.powi(self.step as i32);
        let c2 = 1.0 - b2.powi(self.step as i32);
        let (b1, b2, eps, scale) = (b1 as f32, b2 as f32, self.eps as f32, grad_scale as f32);
        for s in &self.segments {
            let r = s.range();
            let lr = lr_of(&s.name) as f32;
            let (ic1, ic2) = ((1.0 / c1) as f32, (1.0 / c2) as f32);
            let it = params[r.clone()]
                .iter_mut()
                .zip(&grads[r.clone()])
                .zip(&mut self.first_moment[r.clone()])
                .zip(&mut self.second_moment[r]);
            for (((p, &g), m), v) in it {
                let g = g * scale;
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                *p -= lr * (*m * ic1) / ((*v * ic2).sqrt() + eps);
            }
        }
    }

    /// One step where each parameter's learning rate comes from its name, with gradients as
    /// tensors (in `params` order, already clipped): the parameters are read, stepped on the
    /// host and written back.
    pub fn step_per_parameter(
        &mut self,
        grads: &[Tensor],
        lr_of: impl Fn(&str) -> f64,
    ) -> Result<()> {
        let mut flat_grads = Vec::with_capacity(self.first_moment.len());
        for g in grads {
            flat_grads.extend(g.flatten_all()?.to_vec1::<f32>()?);
        }
        let mut params = flatten(&self.params)?;
        self.step_flat(&mut params, &flat_grads, 1.0, lr_of);
        unflatten_into(&self.params, &params)
    }

    /// The moments as one tensor per parameter (for a checkpoint).
    pub fn moments(&self) -> Result<(Vec<Tensor>, Vec<Tensor>)> {
        let as_tensors = |flat: &[f32]| {
            self.segments
                .iter()
                .map(|s| Tensor::from_slice(&flat[s.range()], s.dims.as_slice(), &Device::Cpu))
                .collect::<Result<Vec<_>>>()
        };
        Ok((
            as_tensors(&self.first_moment)?,
            as_tensors(&self.second_moment)?,
        ))
    }

    /// Takes moments back from one tensor per parameter (a checkpoint's).
    pub fn set_moments(&mut self, first: &[Tensor], second: &[Tensor]) -> Result<()> {
        let flat = |ts: &[Tensor]| -> Result<Vec<f32>> {
            let mut out = Vec::with_capacity(self.first_moment.len());
            for t in ts {
                out.extend(t.flatten_all()?.to_vec1::<f32>()?);
            }
            Ok(out)
        };
        let (m, v) = (flat(first)?, flat(second)?);
        if m.len() != self.first_moment.len() || v.len() != self.second_moment.len() {
            candle_core::bail!(
                "optimizer moments hold {} and {} values for {} parameters",
                m.len(),
                v.len(),
                self.first_moment.len()
            );
        }
        self.first_moment = m;
        self.second_moment = v;
        Ok(())
    }
}
