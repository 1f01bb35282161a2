//! Pre-processing ahead of the model: a background thread decodes (and letterboxes) the next images
//! while the caller runs the detector on the current ones, so that JPEG decoding (about 1.7 ms per
//! 640x480 frame) and the letterbox (about 1 ms) overlap inference instead of adding to it:
//! together they were 15 % of the model's time at 320 on two cores. The thread runs at idle
//! priority, in the gaps ONNX Runtime's intra-op threads leave (docs/inference.md, "Measured").

use std::path::PathBuf;
use std::sync::mpsc;
use std::thread::JoinHandle;

use gazegate_dataset::Letterbox;
use image::RgbImage;

use crate::{Error, preprocess};

/// One image read ahead.
#[derive(Debug)]
pub struct Decoded {
    /// The file.
    pub path: PathBuf,
    /// The decoded image, or why it could not be read.
    pub image: Result<RgbImage, Error>,
    /// With [`DecodeAhead::letterboxed`]: the model input `[3, H, W]`
    /// ([`preprocess::prepare_batch`] of the one image) and its letterbox.
    pub input: Option<(Vec<f32>, Letterbox)>,
}

/// Images decoded in order by a background thread, at most `depth` ahead of the consumer.
/// Dropping it stops the thread after the image in hand.
pub struct DecodeAhead {
    rx: Option<mpsc::Receiver<Decoded>>,
    worker: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for DecodeAhead {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DecodeAhead").finish_non_exhaustive()
    }
}

impl DecodeAhead {
    /// Start decoding `files` (each with [`preprocess::decode`]), keeping up to `depth` decoded
    /// images waiting.
    pub fn new(files: Vec<PathBuf>, depth: usize) -> Self {
        Self::start(files, depth, None)
    }

    /// As [`DecodeAhead::new`], each image also letterboxed into a model input of `size`
    /// (`(w, h)`, [`Detector::input_size`](crate::Detector::input_size)).
    pub fn letterboxed(files: Vec<PathBuf>, depth: usize, size: (u32, u32)) -> Self {
        Self::start(files, depth, Some(size))
    }

    fn start(files: Vec<PathBuf>, depth: usize, size: Option<(u32, u32)>) -> Self {
        let (tx, rx) = mpsc::sync_channel(depth.max(1));
        let worker = std::thread::Builder::new()
            .name("gazegate-decode".into())
            .spawn(move || {
                idle_priority();
                for path in files {
                    let image = preprocess::decode(&path);
                    let input = match (&image, size) {
                        (Ok(img), Some(s)) => {
                            let (input, mut boxes) =
                                preprocess::prepare_batch(std::slice::from_ref(img), s);
                            boxes.pop().map(|b| (input, b))
                        }
                        _ => None,
                    };
                    if tx.send(Decoded { path, image, input }).is_err() {
                        return;
                    }
                }
            })
            .ok();
        Self {
            rx: Some(rx),
            worker,
        }
    }
}

/// Run the calling thread only when a core would otherwise idle (Linux `SCHED_IDLE`). ONNX
/// Runtime's intra-op threads meet at a barrier after every parallel operator, so a decoder
/// given equal share of a core would stall both of them; at idle priority it fills the gaps
/// where they wait. Elsewhere, or if the call is refused, the thread keeps normal priority.
fn idle_priority() {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param for SCHED_IDLE.
        let _ = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
    }
}

impl Iterator for DecodeAhead {
    type Item = Decoded;

    fn next(&mut self) -> Option<Self::Item> {
        self.rx.as_ref()?.recv().ok()
    }
}

impl Drop for DecodeAhead {
    fn drop(&mut self) {
        // Closing the channel first ends the thread at its next send.
        drop(self.rx.take());
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_arrive_in_order_with_their_errors_and_an_early_drop_stops_the_thread() {
        let dir = tempfile::tempdir().unwrap();
        let mut files = Vec::new();
        for i in 0..5u8 {
            let p = dir.path().join(format!("{i}.png"));
            RgbImage::from_pixel(12 + u32::from(i), 11, image::Rgb([i, 0, 0]))
                .save(&p)
                .unwrap();
            files.push(p);
        }
        let broken = dir.path().join("broken.jpg");
        std::fs::write(&broken, b"not a jpeg").unwrap();
        files.insert(2, broken.clone());
        let got: Vec<_> = DecodeAhead::new(files.clone(), 2).collect();
        assert_eq!(
            got.iter().map(|d| d.path.clone()).collect::<Vec<_>>(),
            files
        );
        assert_eq!(got[0].image.as_ref().unwrap().width(), 12);
        assert_eq!(got[5].image.as_ref().unwrap().width(), 16);
        assert!(got.iter().all(|d| d.input.is_none()));
        let e = got[2].image.as_ref().unwrap_err().to_string();
        assert!(e.contains("broken.jpg"), "{e}");
        // Letterboxed: exactly the caller's own pre-processing of each image.
        for d in DecodeAhead::letterboxed(files.clone(), 2, (32, 32)) {
            match (&d.image, &d.input) {
                (Ok(img), Some((input, letterbox))) => {
                    let (want, boxes) =
                        preprocess::prepare_batch(std::slice::from_ref(img), (32, 32));
                    assert_eq!((input, letterbox), (&want, &boxes[0]));
                }
                (Err(_), None) => assert_eq!(d.path, broken),
                _ => panic!(
                    "{}: an image without its input or the reverse",
                    d.path.display()
                ),
            }
        }
        // Taking one and dropping the rest must not hang.
        let mut early = DecodeAhead::new(files, 1);
        assert!(early.next().is_some());
        drop(early);
    }
}
