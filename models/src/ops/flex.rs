//! Host access to Flex tensors for the fast ops: their `f32` data as slices, and views whose rows
//! are contiguous (channel slices such as `chunk`'s, the gradient slices of a concatenation)
//! read in place or copied on the pool.
//!
//! Why our own copy: Flex makes a view contiguous on the calling thread, which in the trainer is
//! Burn's thread while the pool waits (`perf`, issue 23: a fifth of that thread's time at 640 px).

use std::mem::MaybeUninit;

use burn::backend::flex::FlexTensor;
use burn::prelude::*;

use super::buffer::par_written;

/// `t` in a contiguous row-major layout: `t` itself when it already is one, else a copy made image
/// by image on the pool (for 4-D `f32` views with contiguous rows) or by Flex.
pub(crate) fn contiguous(t: FlexTensor) -> FlexTensor {
    if t.as_slice::<f32>().is_some() {
        return t;
    }
    let Some(view) = RowView::of(&t) else {
        return t.to_contiguous();
    };
    let [n, c, h, w] = view.dims;
    let image = c * h * w;
    // SAFETY: `copy_channels` writes all of its `c·h·w` output.
    let data = unsafe { par_written(n * image, image, true, |b, o| view.copy_channels(b, 0, o)) };
    FlexTensor::from_data(TensorData::new(data, [n, c, h, w]))
}

/// `t` itself when it is a [`RowView`], else a contiguous copy (which always is one).
pub(crate) fn as_row_view(t: FlexTensor) -> FlexTensor {
    match RowView::of(&t) {
        Some(_) => t,
        None => contiguous(t),
    }
}

/// A 4-D `f32` tensor whose rows are contiguous: element `(b, c, y, x)` at
/// `data[off + b·s₀ + c·s₁ + y·s₂ + x]`. Contiguous tensors and channel slices of them are such
/// views; transposed ones are not.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowView<'a> {
    data: &'a [f32],
    off: usize,
    strides: [usize; 3],
    /// `[N, C, H, W]`.
    pub dims: [usize; 4],
}

impl<'a> RowView<'a> {
    /// The view of `t`, when it is 4-D `f32` with unit column stride, non-negative strides and
    /// every element inside its storage.
    pub fn of(t: &'a FlexTensor) -> Option<Self> {
        if t.dtype() != burn::tensor::DType::F32 {
            return None;
        }
        let layout = t.layout();
        let (shape, strides) = (layout.shape(), layout.strides());
        if shape.num_dims() != 4 || (strides[3] != 1 && shape[3] > 1) {
            return None;
        }
        let dims = [shape[0], shape[1], shape[2], shape[3]];
        let s: [usize; 3] = [
            usize::try_from(strides[0]).ok()?,
            usize::try_from(strides[1]).ok()?,
            usize::try_from(strides[2]).ok()?,
        ];
        let data: &[f32] = t.storage();
        let off = layout.start_offset();
        if dims.contains(&0) {
            return None;
        }
        let last =
            off + (dims[0] - 1) * s[0] + (dims[1] - 1) * s[1] + (dims[2] - 1) * s[2] + dims[3];
        (last <= data.len()).then_some(RowView {
            data,
            off,
            strides: s,
            dims,
        })
    }

    /// Writes all of `out` with channels `c0 ..` of image `b`, `[k, H, W]` row-major, where
    /// `out` holds `k` whole planes and `c0 + k` is within the channels.
    pub fn copy_channels(&self, b: usize, c0: usize, out: &mut [MaybeUninit<f32>]) {
        let [_, c, h, w] = self.dims;
        let k = out.len() / (h * w);
        assert!(
            k * h * w == out.len() && c0 + k <= c && b < self.dims[0],
            "copy_channels: range"
        );
        for (i, plane) in out.chunks_exact_mut(h * w).enumerate() {
            let base = self.off + b * self.strides[0] + (c0 + i) * self.strides[1];
            for (y, row) in plane.chunks_exact_mut(w).enumerate() {
                row.write_copy_of_slice(&self.data[base + y * self.strides[2]..][..w]);
            }
        }
    }
}

/// A 4-D `f32` tensor each of whose images is one contiguous `[C, H, W]` block, the blocks a
/// fixed stride apart: contiguous tensors, and channel slices of them (`chunk`'s halves), read
/// in place.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Images<'a> {
    data: &'a [f32],
    off: usize,
    stride: usize,
    len: usize,
}

impl<'a> Images<'a> {
    /// The blocks of `t`, when it is such a tensor.
    pub fn of(t: &'a FlexTensor) -> Option<Self> {
        let v = RowView::of(t)?;
        let [_, c, h, w] = v.dims;
        let planes_packed = (h == 1 || v.strides[2] == w) && (c == 1 || v.strides[1] == h * w);
        planes_packed.then_some(Images {
            data: v.data,
            off: v.off,
            stride: v.strides[0],
            len: c * h * w,
        })
    }

    /// Image `b`, `[C, H, W]` row-major.
    pub fn image(&self, b: usize) -> &'a [f32] {
        &self.data[self.off + b * self.stride..][..self.len]
    }
}

/// `t` itself when its images are [`Images`] blocks, else a contiguous copy (which always has
/// them).
pub(crate) fn as_image_blocks(t: FlexTensor) -> FlexTensor {
    match Images::of(&t) {
        Some(_) => t,
        None => contiguous(t),
    }
}

/// The data of a contiguous `f32` tensor.
pub(crate) fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("contiguous f32 tensor")
}

/// The data of an `f32` tensor, copied to the host.
pub(crate) fn to_vec(t: &FlexTensor) -> Vec<f32> {
    slice(&contiguous(t.clone())).to_vec()
}

/// The dimensions of a 4-D tensor.
pub(crate) fn dims4(t: &FlexTensor) -> [usize; 4] {
    let s = t.layout().shape();
    [s[0], s[1], s[2], s[3]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;

    fn flex(t: Tensor<4>) -> FlexTensor {
        t.try_into_primitive::<Flex>().expect("plain Flex")
    }

    #[test]
    fn channel_slices_are_read_in_place_and_transposes_are_not() {
        let device = Device::flex();
        let values: Vec<f32> = (0..2 * 6 * 3 * 4).map(|v| v as f32).collect();
        let x = Tensor::<4>::from_data(TensorData::new(values, [2, 6, 3, 4]), &device);
        let half = flex(x.clone().narrow(1, 3, 3));
        let blocks = Images::of(&half).expect("a channel slice has image blocks");
        // Image 1, channels 3..6: elements from (1·6 + 3)·12 on, 36 in a row.
        let want: Vec<f32> = (108..144).map(|v| v as f32).collect();
        assert_eq!(blocks.image(1), &want[..]);
        assert!(Images::of(&flex(x.clone())).is_some(), "contiguous");
        let swapped = flex(x.swap_dims(2, 3));
        assert!(
            Images::of(&swapped).is_none(),
            "a transpose has no row blocks"
        );
        let copied = as_image_blocks(swapped);
        assert!(Images::of(&copied).is_some(), "copied into blocks");
    }
}
