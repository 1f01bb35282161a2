// scratch: not committed
use gazegate_dataset::*;
fn main() {
    if std::env::var("STATS").is_ok() { stats(); return; }
    if std::env::var("TIMING").is_ok() { timing(); jpeg_timing(); return; }
    if std::env::var("WRITE").is_ok() { write_some(); return; }
    if std::env::var("RENDER").is_ok() { render_only(); return; }
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(0);
    let (w, h): (u32, u32) = std::env::var("SMALL").map(|_| (320, 240)).unwrap_or((640, 480));
    let cols = 3; let rows = 3;
    let mut grid = image::RgbImage::new(w * cols, h * rows);
    let pre = std::env::var("PRE").is_ok();
    let mut idx = 0usize;
    for i in 0..(cols*rows) as usize {
        let (mut rng, scene) = loop {
            let mut rng = image_rng(seed, idx); idx += 1;
            let scene = Scene::random(&mut rng, w, h);
            if !pre || (scene.hands.iter().any(|h| h.role == HandRole::Reaching(0)) && scene.cartons[0].solid.bbox().width() > w as f32 * 0.25) { break (rng, scene); }
        };
        let mut img = scene.render(&mut rng);
        for l in scene.labels() {
            let b = l.bbox.to_xyxy_px(w as f32, h as f32);
            let c = if l.class == 0 { image::Rgb([0,255,0]) } else { image::Rgb([255,0,255]) };
            let r = imageproc::rect::Rect::at(b.x1 as i32, b.y1 as i32).of_size(b.width().max(1.0) as u32, b.height().max(1.0) as u32);
            imageproc::drawing::draw_hollow_rect_mut(&mut img, r, c);
        }
        let g = scene.gaze.point;
        imageproc::drawing::draw_cross_mut(&mut img, image::Rgb([255,0,0]), g.x as i32, g.y as i32);
        imageproc::drawing::draw_hollow_circle_mut(&mut img, (g.x as i32, g.y as i32), 6, image::Rgb([255,0,0]));
        eprintln!("{i}: {} cartons {:?} hands {:?} gaze {:?}", scene.cartons.len(), scene.cartons.iter().map(|c| (c.kind, c.grasp)).collect::<Vec<_>>(), scene.hands.iter().map(|h| h.role).collect::<Vec<_>>(), scene.gaze_box());
        image::imageops::replace(&mut grid, &img, (i as u32 % cols * w) as i64, (i as u32 / cols * h) as i64);
    }
    let small = image::imageops::resize(&grid, w*cols/2, h*rows/2, image::imageops::FilterType::Triangle);
    small.save(format!("/tmp/synth_grid_{seed}.png")).unwrap();
    // one full res
    let mut rng = image_rng(seed, 0);
    let scene = Scene::random(&mut rng, w, h);
    scene.render(&mut rng).save(format!("/tmp/synth_one_{seed}.png")).unwrap();
}
#[allow(dead_code)]
pub fn stats() {
    let n = 2000;
    let mut pc = [0usize; 2]; let mut bg = 0; let mut gaze = 0; let mut reach = 0; let mut hands_on_ng_frames = 0; let mut ng_frames = 0;
    let mut kinds = std::collections::BTreeMap::new(); let mut grips = std::collections::BTreeMap::new(); let mut nhands = [0usize;3];
    for i in 0..n {
        let s = Scene::random(&mut image_rng(99, i), 640, 480);
        let l = s.labels();
        bg += l.is_empty() as usize;
        for x in &l { pc[x.class] += 1; }
        gaze += s.gaze_box().is_some() as usize;
        for c in &s.cartons { *kinds.entry(format!("{:?}", c.kind)).or_insert(0) += 1; if let Grasp::Held(g) = c.grasp { *grips.entry(format!("{g:?}")).or_insert(0)+=1; } }
        reach += s.hands.iter().filter(|h| matches!(h.role, HandRole::Reaching(_))).count();
        nhands[s.hands.len()] += 1;
        if !l.iter().any(|x| x.class == 0) { ng_frames += 1; hands_on_ng_frames += (!s.hands.is_empty()) as usize; }
    }
    eprintln!("n {n} classes {pc:?} ratio {:.2} bg {bg} gaze_on_box {:.3} reaching hands {reach} hands-per-frame {nhands:?} no-grasp frames with hands {hands_on_ng_frames}/{ng_frames}", pc[1] as f64/pc[0] as f64, gaze as f64/n as f64);
    eprintln!("{kinds:?}\n{grips:?}");
}
#[allow(dead_code)]
pub fn timing() {
    for (w, h) in [(320u32, 240u32), (640, 480)] {
        let n = 300;
        let t = std::time::Instant::now();
        for i in 0..n { std::hint::black_box(Scene::random(&mut image_rng(1, i), w, h)); }
        let a = t.elapsed().as_secs_f64() / n as f64 * 1e3;
        let scenes: Vec<_> = (0..n).map(|i| { let mut r = image_rng(1, i); (Scene::random(&mut r, w, h), r) }).collect();
        let t = std::time::Instant::now();
        let imgs: Vec<_> = scenes.into_iter().map(|(s, mut r)| s.render(&mut r)).collect();
        let b = t.elapsed().as_secs_f64() / n as f64 * 1e3;
        let t = std::time::Instant::now();
        for img in &imgs { let mut v = Vec::new(); image::codecs::jpeg::JpegEncoder::new_with_quality(&mut v, 90).encode_image(img).unwrap(); std::hint::black_box(v); }
        let c = t.elapsed().as_secs_f64() / n as f64 * 1e3;
        eprintln!("{w}x{h}: scene {a:.3} ms, render {b:.3} ms, jpeg(image) {c:.3} ms");
    }
}
#[allow(dead_code)]
pub fn jpeg_timing() {
    for (w, h) in [(320u32, 240u32), (640, 480)] {
        let n = 200;
        let imgs: Vec<_> = (0..n).map(|i| { let mut r = image_rng(1, i); Scene::random(&mut r, w, h).render(&mut r) }).collect();
        let t = std::time::Instant::now();
        let mut bytes = 0; let mut hash = 0u64;
        for img in &imgs {
            let mut out = Vec::new();
            let mut e = jpeg_encoder::Encoder::new(&mut out, 90);
            e.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_2_0);
            e.encode(img.as_raw(), w as u16, h as u16, jpeg_encoder::ColorType::Rgb).unwrap();
            bytes += out.len();
            for b in &out { hash = hash.wrapping_mul(31).wrapping_add(*b as u64); }
        }
        let c = t.elapsed().as_secs_f64() / n as f64 * 1e3;
        eprintln!("{w}x{h}: jpeg-encoder {c:.3} ms, {} bytes avg, hash {hash:x}", bytes / n);
    }
}
#[allow(dead_code)]
pub fn write_some() {
    let _ = std::fs::remove_dir_all("/tmp/synth_out");
    let s = synthesize(&SynthConfig { images: 12, seed: 42, ..SynthConfig::default() }, std::path::Path::new("/tmp/synth_out"), &|_| {}).unwrap();
    eprintln!("{s:?}");
    for i in [3usize, 7] {
        let img = image::open(format!("/tmp/synth_out/images/train/synth_{i:06}.jpg")).unwrap();
        img.save(format!("/tmp/synth_out_{i}.png")).unwrap();
    }
}
#[allow(dead_code)]
pub fn render_only() {
    let scenes: Vec<_> = (0..400).map(|i| { let mut r = image_rng(1, i); (Scene::random(&mut r, 640, 480), r) }).collect();
    let t = std::time::Instant::now();
    for (s, mut r) in scenes { std::hint::black_box(s.render(&mut r)); }
    eprintln!("render 640: {:.3} ms", t.elapsed().as_secs_f64() / 400.0 * 1e3);
}
