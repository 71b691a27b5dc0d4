//! Camera images: PNG and JPEG through the `image` crate, always as RGB8.

use super::error::{Error, Result};
use image::RgbImage;
use std::path::Path;

/// Reads a PNG or JPEG (by content, not by extension) as RGB8.
pub fn read_rgb_image(path: &Path) -> Result<RgbImage> {
    let reader = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let decoded = reader.decode().map_err(|source| Error::Image { path: path.to_path_buf(), source })?;
    Ok(decoded.into_rgb8())
}

/// Writes an RGB8 image; the format follows the extension (`.png`, `.jpg`).
pub fn write_rgb_image(path: &Path, image: &RgbImage) -> Result<()> {
    image.save(path).map_err(|source| Error::Image { path: path.to_path_buf(), source })
}

/// Encodes an image as PNG in memory (for HTTP responses).
pub fn encode_png(image: &image::DynamicImage) -> Vec<u8> {
    let mut bytes = Vec::new();
    // Encoding RGB8/L8 into a Vec cannot fail: no I/O, supported colour types.
    let _ = image.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png);
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_and_jpeg_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let image = RgbImage::from_fn(32, 16, |x, y| image::Rgb([x as u8 * 8, y as u8 * 16, 128]));
        let png = dir.path().join("a.png");
        write_rgb_image(&png, &image).unwrap();
        assert_eq!(read_rgb_image(&png).unwrap(), image);
        let jpg = dir.path().join("a.jpg");
        write_rgb_image(&jpg, &image).unwrap();
        let lossy = read_rgb_image(&jpg).unwrap();
        assert_eq!(lossy.dimensions(), (32, 16));
        let max_error = lossy.as_raw().iter().zip(image.as_raw()).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
        assert!(max_error < 40, "JPEG error {max_error}");
    }

    #[test]
    fn rejects_truncated_and_garbage_images_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let image = RgbImage::new(64, 64);
        let png = dir.path().join("full.png");
        write_rgb_image(&png, &image).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        let cut = dir.path().join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let message = read_rgb_image(&cut).unwrap_err().to_string();
        assert!(message.contains("cut.png"), "{message}");
        let garbage = dir.path().join("garbage.jpg");
        std::fs::write(&garbage, b"this is not an image at all").unwrap();
        let message = read_rgb_image(&garbage).unwrap_err().to_string();
        assert!(message.contains("garbage.jpg"), "{message}");
    }
}
