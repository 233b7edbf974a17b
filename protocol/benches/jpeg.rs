//! JPEG codec bench, all candidates in one run on the same synthetic 1280×720 desk scene,
//! quality 80, 4:2:0:
//!
//! - encode: our `JpegCodec::encode_rgb` (libjpeg-turbo inside), libjpeg-turbo called
//!   directly, and the pure-Rust `jpeg-encoder` 0.7 (AVX2) with box-averaged chroma (what
//!   libjpeg does) and with its default nearest-sample chroma;
//! - decode (of our encoder's output): our `JpegCodec::decode_rgb` (zune-jpeg inside, with its
//!   header and limit checks) and libjpeg-turbo;
//! - stereo: `encode_stereo` (two threads) against two sequential `encode_rgb` calls.
//!
//! Run: `cargo bench -p kubi-protocol --features bench-turbojpeg --bench jpeg`
//! (needs `libturbojpeg0-dev`). Before the criterion timings it prints encoded sizes and PSNR,
//! and medians of the same cases run round-robin (robust ratios on a shared machine).
//! Results and the decision they support: `docs/benchmarks.md`, section "JPEG codec".

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use jpeg_encoder::{ChromaSubsamplingMethod, ColorType, Encoder, SamplingFactor};
use kubi_protocol::jpeg::{DecodeLimits, JpegCodec};
use kubi_protocol::test_scene;
use turbojpeg::{Compressor, Decompressor, Image, PixelFormat, Subsamp};

const W: u32 = 1280;
const H: u32 = 720;
const QUALITY: u8 = 80;

fn turbo_compressor() -> Compressor {
    let mut c = Compressor::new().expect("turbojpeg compressor");
    c.set_quality(i32::from(QUALITY));
    c.set_subsamp(Subsamp::Sub2x2);
    c
}

fn turbo_encode(c: &mut Compressor, rgb: &[u8]) -> Vec<u8> {
    let image = Image {
        pixels: rgb,
        width: W as usize,
        pitch: W as usize * 3,
        height: H as usize,
        format: PixelFormat::RGB,
    };
    c.compress_to_vec(image).expect("turbojpeg encode")
}

fn turbo_decode(d: &mut Decompressor, jpeg: &[u8]) -> Vec<u8> {
    let header = d.read_header(jpeg).expect("turbojpeg header");
    let mut pixels = vec![0u8; header.width * header.height * 3];
    let image = Image {
        pixels: pixels.as_mut_slice(),
        width: header.width,
        pitch: header.width * 3,
        height: header.height,
        format: PixelFormat::RGB,
    };
    d.decompress(jpeg, image).expect("turbojpeg decode");
    pixels
}

fn jpeg_encoder(rgb: &[u8], chroma: ChromaSubsamplingMethod) -> Vec<u8> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    let mut encoder = Encoder::new(&mut out, QUALITY);
    encoder.set_sampling_factor(SamplingFactor::F_2_2);
    encoder.set_chroma_subsampling_method(chroma);
    encoder
        .encode(rgb, W as u16, H as u16, ColorType::Rgb)
        .expect("jpeg-encoder encode");
    out
}

fn ours_decode(jpeg: &[u8]) -> Vec<u8> {
    JpegCodec::decode_rgb(jpeg, DecodeLimits::default())
        .expect("decode")
        .data
}

/// Size and quality, printed once: criterion measures only time.
fn print_quality(left: &[u8], codec: &JpegCodec, d: &mut Decompressor) {
    println!("scene {W}x{H} RGB8, quality {QUALITY}, 4:2:0");
    let ours = codec.encode_rgb(left, W, H).expect("encode");
    let candidates = [
        ("kubi encode_rgb (libjpeg-turbo)", ours.clone()),
        (
            "turbojpeg direct",
            turbo_encode(&mut turbo_compressor(), left),
        ),
        (
            "jpeg-encoder, averaged chroma",
            jpeg_encoder(left, ChromaSubsamplingMethod::Average),
        ),
        (
            "jpeg-encoder, nearest chroma",
            jpeg_encoder(left, ChromaSubsamplingMethod::Nearest),
        ),
    ];
    for (name, jpeg) in &candidates {
        println!(
            "{name:32} {:6} bytes  PSNR {:.2} dB (zune-jpeg decode)  {:.2} dB (turbo decode)",
            jpeg.len(),
            test_scene::psnr(left, &ours_decode(jpeg)),
            test_scene::psnr(left, &turbo_decode(d, jpeg)),
        );
    }
    println!(
        "zune-jpeg vs libjpeg-turbo decode of the same file: PSNR {:.2} dB",
        test_scene::psnr(&ours_decode(&ours), &turbo_decode(d, &ours))
    );
}

/// One timed call of a round-robin case.
type Case<'a> = Box<dyn FnMut() + 'a>;

/// The same cases as the criterion groups, called round-robin (one call of each per round) and
/// summarised by their medians. Criterion runs one function after another, so on a shared
/// machine a change in background load between two functions skews their ratio; round-robin
/// spreads the load over all cases alike, which makes the ratios trustworthy.
fn print_interleaved(left: &[u8], right: &[u8], codec: JpegCodec, ours: &[u8], rounds: usize) {
    let mut compressor = turbo_compressor();
    let mut decompressor = Decompressor::new().expect("turbojpeg decompressor");
    let mut cases: Vec<(&str, Case<'_>)> = vec![
        (
            "encode kubi_encode_rgb",
            Box::new(|| drop(black_box(codec.encode_rgb(left, W, H)))),
        ),
        (
            "encode turbojpeg",
            Box::new(move || drop(black_box(turbo_encode(&mut compressor, left)))),
        ),
        (
            "encode jpeg-encoder_average",
            Box::new(|| {
                drop(black_box(jpeg_encoder(
                    left,
                    ChromaSubsamplingMethod::Average,
                )))
            }),
        ),
        (
            "encode jpeg-encoder_nearest",
            Box::new(|| {
                drop(black_box(jpeg_encoder(
                    left,
                    ChromaSubsamplingMethod::Nearest,
                )))
            }),
        ),
        (
            "decode kubi_decode_rgb_zune-jpeg",
            Box::new(|| drop(black_box(ours_decode(ours)))),
        ),
        (
            "decode turbojpeg",
            Box::new(move || drop(black_box(turbo_decode(&mut decompressor, ours)))),
        ),
        (
            "stereo kubi_encode_stereo_2_threads",
            Box::new(|| drop(black_box(codec.encode_stereo(left, right, W, H)))),
        ),
        (
            "stereo kubi_2x_encode_rgb_sequential",
            Box::new(|| {
                drop(black_box(codec.encode_rgb(left, W, H)));
                drop(black_box(codec.encode_rgb(right, W, H)));
            }),
        ),
    ];
    let mut times = vec![Vec::with_capacity(rounds); cases.len()];
    for _ in 0..rounds {
        for ((_, case), t) in cases.iter_mut().zip(&mut times) {
            let start = Instant::now();
            case();
            t.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    println!("round-robin medians over {rounds} rounds:");
    for ((name, _), mut t) in cases.iter().zip(times) {
        t.sort_by(f64::total_cmp);
        println!("  {name:38} {:7.3} ms", t[t.len() / 2]);
    }
}

fn jpeg(c: &mut Criterion) {
    let (left, right) = test_scene::stereo_pair(W, H);
    let codec = JpegCodec::new(QUALITY).expect("quality");
    let mut compressor = turbo_compressor();
    let mut decompressor = Decompressor::new().expect("turbojpeg decompressor");
    print_quality(&left, &codec, &mut decompressor);
    let ours = codec.encode_rgb(&left, W, H).expect("encode");
    print_interleaved(&left, &right, codec, &ours, 100);

    let mut g = c.benchmark_group("encode_1280x720");
    g.bench_function("kubi_encode_rgb", |b| {
        b.iter(|| codec.encode_rgb(black_box(&left), W, H).expect("encode"))
    });
    g.bench_function("turbojpeg", |b| {
        b.iter(|| turbo_encode(&mut compressor, black_box(&left)))
    });
    g.bench_function("jpeg-encoder_average", |b| {
        b.iter(|| jpeg_encoder(black_box(&left), ChromaSubsamplingMethod::Average))
    });
    g.bench_function("jpeg-encoder_nearest", |b| {
        b.iter(|| jpeg_encoder(black_box(&left), ChromaSubsamplingMethod::Nearest))
    });
    g.finish();

    let mut g = c.benchmark_group("decode_1280x720");
    g.bench_function("kubi_decode_rgb_zune-jpeg", |b| {
        b.iter(|| ours_decode(black_box(&ours)))
    });
    g.bench_function("turbojpeg", |b| {
        b.iter(|| turbo_decode(&mut decompressor, black_box(&ours)))
    });
    g.finish();

    let mut g = c.benchmark_group("encode_stereo_2x1280x720");
    g.bench_function("kubi_encode_stereo_2_threads", |b| {
        b.iter(|| {
            codec
                .encode_stereo(black_box(&left), black_box(&right), W, H)
                .expect("encode")
        })
    });
    g.bench_function("kubi_2x_encode_rgb_sequential", |b| {
        b.iter(|| {
            (
                codec.encode_rgb(black_box(&left), W, H).expect("encode"),
                codec.encode_rgb(black_box(&right), W, H).expect("encode"),
            )
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    // Short windows: with the round-robin pass, the whole bench takes well under two minutes.
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5))
        .sample_size(40);
    targets = jpeg
}
criterion_main!(benches);
