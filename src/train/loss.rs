//! E.T.'s training objective (alexpashevich/E.T. alfred/model/transformer.py `compute_batch_loss`):
//! action cross-entropy with padded steps zeroed then averaged over all B x T positions, object
//! cross-entropy over interaction steps, and 0.1 x MSE for the progress and subgoal regressions
//! (also zeroed on padding and averaged over B x T).

use candle_core::{Result, Tensor, D};

use crate::policy::et::Outputs;
use crate::train::data::Targets;
use crate::vocab::Action;

pub const PROGRESS_WEIGHT: f64 = 0.1;
pub const SUBGOAL_WEIGHT: f64 = 0.1;

/// The weighted total (differentiable) and its parts (for logging).
pub struct Losses {
    pub total: Tensor,
    pub action: f32,
    pub object: f32,
    pub progress: f32,
    pub subgoal: f32,
}

/// Per-row negative log-likelihood of `targets` under `logits` (N, C).
fn nll_rows(logits: &Tensor, targets: &Tensor) -> Result<Tensor> {
    let logp = candle_nn::ops::log_softmax(logits, D::Minus1)?;
    logp.gather(&targets.unsqueeze(1)?, 1)?.squeeze(1)?.neg()
}

/// Teacher-forced action accuracy: (argmax hits, real steps).
pub fn action_hits(out: &Outputs, tg: &Targets) -> Result<(f32, f32)> {
    let hits = out.action.argmax(D::Minus1)?.eq(&tg.actions)?.to_dtype(tg.step_mask.dtype())?;
    Ok(((hits * &tg.step_mask)?.sum_all()?.to_scalar()?, tg.step_mask.sum_all()?.to_scalar()?))
}

/// The class the policy names at each of the expert's interaction steps (`Targets::object_pos` order):
/// the argmax but class 0 (None), as the policy's decision takes it.
pub fn predicted_objects(out: &Outputs, tg: &Targets) -> Result<Vec<u32>> {
    if tg.object_pos.dim(0)? == 0 {
        return Ok(Vec::new());
    }
    let c = out.object.dim(D::Minus1)?;
    let rows = out.object.reshape(((), c))?.index_select(&tg.object_pos, 0)?.narrow(1, 1, c - 1)?;
    Ok(rows.argmax(D::Minus1)?.to_vec1::<u32>()?.into_iter().map(|p| p + 1).collect())
}

/// Teacher-forced object accuracy at the expert's interaction steps: (hits, steps).
pub fn object_hits(out: &Outputs, tg: &Targets) -> Result<(f32, f32)> {
    let predicted = predicted_objects(out, tg)?;
    let hits = predicted.iter().zip(tg.object_cls.to_vec1::<u32>()?).filter(|(p, t)| **p == *t).count();
    Ok((hits as f32, predicted.len() as f32))
}

/// Agreement at each sample's first move (MoveAhead or a rotation: ALFRED's expert opens with a look, which
/// a policy rarely misses, so the first move is where it first chooses a way): (hits, samples that have one).
pub fn first_move_hits(out: &Outputs, tg: &Targets) -> Result<(f32, f32)> {
    let moves = [Action::MoveAhead, Action::RotateLeft, Action::RotateRight].map(|a| a.vocab_index() as u32);
    let predicted: Vec<Vec<u32>> = out.action.argmax(D::Minus1)?.to_vec2()?;
    let (actions, mask): (Vec<Vec<u32>>, Vec<Vec<f32>>) = (tg.actions.to_vec2()?, tg.step_mask.to_vec2()?);
    let (mut hits, mut n) = (0.0, 0.0);
    for ((p, a), m) in predicted.iter().zip(&actions).zip(&mask) {
        if let Some(t) = (0..a.len()).find(|&t| m[t] > 0.0 && moves.contains(&a[t])) {
            n += 1.0;
            hits += (p[t] == a[t]) as u8 as f32;
        }
    }
    Ok((hits, n))
}

/// The object cross-entropy over interaction steps (0 for a batch without any).
pub fn object_loss(out: &Outputs, tg: &Targets) -> Result<Tensor> {
    if tg.object_pos.dim(0)? == 0 {
        return Tensor::zeros((), out.object.dtype(), out.object.device());
    }
    let c = out.object.dim(D::Minus1)?;
    let rows = out.object.reshape(((), c))?.index_select(&tg.object_pos, 0)?;
    nll_rows(&rows, &tg.object_cls)?.mean_all()
}

pub fn losses(out: &Outputs, tg: &Targets) -> Result<Losses> {
    let (b, t, a) = out.action.dims3()?;
    let mask = tg.step_mask.flatten_all()?;
    let action_rows = nll_rows(&out.action.reshape((b * t, a))?, &tg.actions.flatten_all()?)?;
    let action = (action_rows * &mask)?.mean_all()?;
    let object = object_loss(out, tg)?;
    let mse = |pred: &Tensor, target: &Tensor| -> Result<Tensor> {
        ((pred - target)?.sqr()?.flatten_all()? * &mask)?.mean_all()
    };
    let progress = mse(&out.progress, &tg.progress)?;
    let subgoal = mse(&out.subgoal, &tg.subgoal)?;
    let total = (((&action + &object)? + (&progress * PROGRESS_WEIGHT)?)? + (&subgoal * SUBGOAL_WEIGHT)?)?;
    let f = |x: &Tensor| x.to_scalar::<f32>();
    Ok(Losses { action: f(&action)?, object: f(&object)?, progress: f(&progress)?, subgoal: f(&subgoal)?, total })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Two samples of 3 steps; logits put 1.0 on the listed argmax.
    fn outputs(actions: [[usize; 3]; 2], objects: [[usize; 3]; 2]) -> Outputs {
        let one_hot = |rows: Vec<usize>, n: usize| {
            let mut v = vec![0f32; rows.len() * n];
            rows.iter().enumerate().for_each(|(i, &k)| v[i * n + k] = 1.0);
            Tensor::from_vec(v, (2, 3, n), &Device::Cpu).unwrap()
        };
        let zeros = Tensor::zeros((2, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
        Outputs {
            action: one_hot(actions.concat(), 20),
            object: one_hot(objects.concat(), 5),
            progress: zeros.clone(),
            subgoal: zeros,
            object_input: Tensor::zeros((2, 3, 1), candle_core::DType::F32, &Device::Cpu).unwrap(),
        }
    }

    #[test]
    fn object_and_first_move_hits_count_what_they_say() {
        let [ahead, left, down, pickup] = [Action::MoveAhead, Action::RotateLeft, Action::LookDown, Action::PickupObject].map(Action::vocab_index);
        let one = |x: u32| Tensor::new(&[x], &Device::Cpu).unwrap();
        // Sample 0: look, move, pickup; sample 1: look, look, padding (no move).
        let tg = Targets {
            actions: Tensor::from_vec([down, ahead, pickup, down, down, 0].map(|a| a as u32).to_vec(), (2, 3), &Device::Cpu).unwrap(),
            step_mask: Tensor::new(&[[1f32, 1., 1.], [1., 1., 0.]], &Device::Cpu).unwrap(),
            object_pos: one(2),
            object_cls: one(3),
            progress: Tensor::zeros((2, 3), candle_core::DType::F32, &Device::Cpu).unwrap(),
            subgoal: Tensor::zeros((2, 3), candle_core::DType::F32, &Device::Cpu).unwrap(),
        };
        // The policy looks right at step 0 but turns where the expert moves; it names class 3, or None (0).
        let out = outputs([[down, left, pickup], [down, down, ahead]], [[0, 0, 3], [0; 3]]);
        assert_eq!(first_move_hits(&out, &tg).unwrap(), (0.0, 1.0), "only sample 0 has a move");
        assert_eq!(object_hits(&out, &tg).unwrap(), (1.0, 1.0));
        let out = outputs([[down, ahead, pickup], [ahead; 3]], [[0, 0, 0], [0; 3]]);
        assert_eq!(first_move_hits(&out, &tg).unwrap(), (1.0, 1.0));
        assert_eq!(object_hits(&out, &tg).unwrap(), (0.0, 1.0), "None is never the argmax");
    }
}
