//! PNG and GIF encoding (the `image` crate).

use anyhow::{Context, Result};

/// Encodes an RGB8 image as PNG.
pub fn png_bytes(width: u32, height: u32, rgb: Vec<u8>) -> Result<Vec<u8>> {
    let img =
        image::RgbImage::from_raw(width, height, rgb).context("image buffer has the wrong size")?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .context("PNG encoding failed")?;
    Ok(out.into_inner())
}

/// Encodes `count` square RGB8 frames as an endlessly looping animated GIF
/// with `delay_ms` per frame; `frame(i, buf)` fills frame `i` into `buf`
/// (`size·size·3` bytes). One frame is held at a time.
pub fn gif_bytes(
    size: u32,
    count: usize,
    delay_ms: u32,
    mut frame: impl FnMut(usize, &mut Vec<u8>) -> Result<()>,
) -> Result<Vec<u8>> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let mut out = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut out, 10);
        enc.set_repeat(Repeat::Infinite)
            .context("GIF encoding failed")?;
        let mut rgb = Vec::new();
        for i in 0..count {
            frame(i, &mut rgb)?;
            let rgba: Vec<u8> = rgb
                .chunks_exact(3)
                .flat_map(|p| [p[0], p[1], p[2], 255])
                .collect();
            let img =
                image::RgbaImage::from_raw(size, size, rgba).context("frame has the wrong size")?;
            let frame =
                image::Frame::from_parts(img, 0, 0, image::Delay::from_numer_denom_ms(delay_ms, 1));
            enc.encode_frame(frame).context("GIF encoding failed")?;
        }
    }
    Ok(out)
}
