//! Model soups: the tensor-by-tensor mean of several fine-tunes of one start (Wortsman et al.,
//! *Model soups: averaging weights of multiple fine-tuned models improves accuracy without
//! increasing inference time*, ICML 2022, the "uniform soup").
//!
//! Fine-tunes that share a start stay in one basin, so their mean is a model of its own and
//! usually a better one than any of them, at the cost of one model at inference. On 50 frames
//! of a new look the seeds of one recipe disagree most on borderline cartons; the soup settles
//! them (docs/transfer.md).

use std::path::Path;

use burn::tensor::TensorData;

use crate::error::Error;
use crate::model::YoloV9;
use crate::precision::Precision;
use crate::weights::Checkpoint;

/// The uniform soup of `ingredients`: every float tensor (BatchNorm statistics included) is the
/// mean of the ingredients' tensors of that name, accumulated in f64. The configuration, class
/// names and training size are the first ingredient's.
///
/// Every ingredient must hold the same tensors with the same shapes and, when they carry class
/// names, the same names; otherwise the error names the ingredient and the first difference.
pub fn soup(ingredients: &[Checkpoint]) -> Result<Checkpoint, Error> {
    let [first, rest @ ..] = ingredients else {
        return Err(Error::Soup {
            path: None,
            reason: "no checkpoints to average".into(),
        });
    };
    for other in rest {
        check_same_network(first, other)?;
    }
    let n = ingredients.len() as f64;
    let mut out = first.clone();
    for (name, data) in &mut out.tensors {
        let mut sum: Vec<f64> = values(data).iter().map(|&v| f64::from(v)).collect();
        for other in rest {
            for (s, &v) in sum.iter_mut().zip(values(&other.tensors[name])) {
                *s += f64::from(v);
            }
        }
        let mean: Vec<f32> = sum.into_iter().map(|s| (s / n) as f32).collect();
        *data = TensorData::new(mean, data.shape().to_vec());
    }
    Ok(out)
}

/// [`soup`] the ingredients, load the mean into the network they describe (every tensor must
/// map) and save it at `path` as a native checkpoint with the first ingredient's class names
/// and training size; returns the model.
pub fn write_soup(
    ingredients: &[Checkpoint],
    path: &Path,
    precision: Precision,
) -> Result<YoloV9, Error> {
    let mean = soup(ingredients)?;
    let (model, report) = YoloV9::from_checkpoint(&mean, None, &crate::default_device())?;
    if !report.is_exact() {
        return Err(Error::Soup {
            path: Some(mean.path),
            reason: format!("not every tensor maps: {}", report.mismatch_summary()),
        });
    }
    model.write_checkpoint(path, precision, mean.meta.as_ref())?;
    Ok(model)
}

/// A checkpoint's f32 values (they are widened to f32 when read).
fn values(data: &TensorData) -> &[f32] {
    data.as_slice::<f32>()
        .expect("checkpoint tensors are widened to f32 when read")
}

/// The same tensor names, shapes and class names as `first`.
fn check_same_network(first: &Checkpoint, other: &Checkpoint) -> Result<(), Error> {
    let differs = |reason: String| Error::Soup {
        path: Some(other.path.clone()),
        reason: format!("{reason} (against {})", first.path.display()),
    };
    if let Some(name) = first
        .tensors
        .keys()
        .find(|k| !other.tensors.contains_key(*k))
    {
        return Err(differs(format!("has no tensor {name}")));
    }
    if let Some(name) = other
        .tensors
        .keys()
        .find(|k| !first.tensors.contains_key(*k))
    {
        return Err(differs(format!("has an extra tensor {name}")));
    }
    for (name, data) in &first.tensors {
        let (a, b) = (data.shape(), other.tensors[name].shape());
        if a != b {
            return Err(differs(format!("tensor {name} is {b:?}, not {a:?}")));
        }
    }
    if let (Some(a), Some(b)) = (&first.meta, &other.meta)
        && a.names != b.names
    {
        return Err(differs(format!("classes {:?}, not {:?}", b.names, a.names)));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Variant, YoloV9, YoloV9Config, default_device, read_checkpoint};

    fn saved(dir: &std::path::Path, name: &str, seed: u64, nc: usize) -> Checkpoint {
        let device = default_device();
        device.seed(seed);
        let model: YoloV9 = YoloV9Config::new(Variant::T).with_nc(nc).init(&device);
        let path = dir.join(name);
        model.save(&path).unwrap();
        read_checkpoint(&path).unwrap()
    }

    #[test]
    fn a_soup_is_the_mean_of_its_ingredients_and_loads_as_the_same_network() {
        let dir = tempfile::tempdir().unwrap();
        let a = saved(dir.path(), "a.safetensors", 1, 2);
        let b = saved(dir.path(), "b.safetensors", 2, 2);
        let c = saved(dir.path(), "c.safetensors", 3, 2);
        let s = soup(&[a.clone(), b.clone(), c.clone()]).unwrap();
        let key = "model.0.conv.weight";
        let (va, vb, vc, vs) = (
            values(&a.tensors[key]),
            values(&b.tensors[key]),
            values(&c.tensors[key]),
            values(&s.tensors[key]),
        );
        assert_ne!(va, vb, "different seeds give different ingredients");
        for i in 0..vs.len() {
            let mean = (va[i] + vb[i] + vc[i]) / 3.0;
            assert!((vs[i] - mean).abs() <= 1e-6, "{i}: {} vs {mean}", vs[i]);
        }
        let (_, report) = YoloV9::from_checkpoint(&s, None, &default_device()).unwrap();
        assert!(report.is_exact(), "{report}");
        let out = dir.path().join("soup.safetensors");
        write_soup(&[a.clone(), b.clone()], &out, Precision::F32).unwrap();
        let back = read_checkpoint(&out).unwrap();
        let saved_mean = values(&back.tensors[key]);
        assert!((saved_mean[0] - (va[0] + vb[0]) / 2.0).abs() <= 1e-6);
        assert_eq!(back.tensors.len(), a.tensors.len());
        let alone = soup(std::slice::from_ref(&a)).unwrap();
        assert_eq!(values(&alone.tensors[key]), va, "a soup of one is itself");
    }

    #[test]
    fn a_soup_of_different_networks_or_of_nothing_is_refused_naming_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let two = saved(dir.path(), "two.safetensors", 1, 2);
        let three = saved(dir.path(), "three.safetensors", 1, 3);
        let err = soup(&[two, three]).unwrap_err().to_string();
        assert!(err.contains("three.safetensors"), "{err}");
        assert!(err.contains("model.22.cv3.0.2"), "names the tensor: {err}");
        let err = soup(&[]).unwrap_err().to_string();
        assert!(err.contains("no checkpoints"), "{err}");
    }
}
