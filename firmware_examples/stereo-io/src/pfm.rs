//! Portable Float Map (the Middlebury and Scene Flow disparity format):
//! `Pf` (one channel), width and height, a scale whose sign gives the byte
//! order, then rows from bottom to top. Infinite values mark unknown pixels.

use std::path::Path;

use anyhow::{bail, Context, Result};

/// A single-channel float image, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height * width` values.
    pub data: Vec<f32>,
}

/// Read a PFM (grey `Pf`; for colour `PF` the first channel is used).
pub fn read(path: &Path) -> Result<FloatImage> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    parse(&bytes).with_context(|| format!("parsing {}", path.display()))
}

/// Parse PFM bytes.
pub fn parse(bytes: &[u8]) -> Result<FloatImage> {
    let mut fields = Vec::new();
    let mut pos = 0;
    while fields.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            bail!("truncated header");
        }
        fields.push(std::str::from_utf8(&bytes[start..pos])?.to_string());
    }
    pos += 1; // the single whitespace byte after the scale
    let channels = match fields[0].as_str() {
        "Pf" => 1,
        "PF" => 3,
        other => bail!("not a PFM (magic '{other}')"),
    };
    let width: usize = fields[1].parse().context("width")?;
    let height: usize = fields[2].parse().context("height")?;
    let scale: f32 = fields[3].parse().context("scale")?;
    let n = width.checked_mul(height).and_then(|n| n.checked_mul(channels)).context("size overflow")?;
    let body = bytes.get(pos..pos + n * 4).context("truncated data")?;
    let mut data = vec![0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            let i = ((height - 1 - y) * width + x) * channels * 4;
            let b = [body[i], body[i + 1], body[i + 2], body[i + 3]];
            data[y * width + x] = if scale < 0.0 { f32::from_le_bytes(b) } else { f32::from_be_bytes(b) };
        }
    }
    Ok(FloatImage { width, height, data })
}

/// Write a little-endian single-channel PFM.
pub fn write(path: &Path, img: &FloatImage) -> Result<()> {
    let mut out = format!("Pf\n{} {}\n-1.0\n", img.width, img.height).into_bytes();
    for y in (0..img.height).rev() {
        for v in &img.data[y * img.width..(y + 1) * img.width] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_rows_and_infinities() {
        let img = FloatImage { width: 3, height: 2, data: vec![1.0, 2.0, f32::INFINITY, 4.0, 5.5, 6.0] };
        let dir = std::env::temp_dir().join(format!("pfm-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.pfm");
        write(&p, &img).unwrap();
        assert_eq!(read(&p).unwrap(), img);
        assert!(parse(b"P6\n1 1\n-1\n").is_err());
        assert!(parse(b"Pf\n2 2\n-1.0\n\0\0").is_err());
    }
}
