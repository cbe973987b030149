//! Every figure is written as SVG and PNG in one size (issue 16 item 4, PNG from the binary):
//! `experiment --figure 7 --out DIR` writes each run's figures and the composite both ways; each
//! PNG is 1200 px wide, as tall as its SVG is shown, and has a drawing on it.

use std::path::Path;

/// The `width="…" height="…"` the SVG is shown at, px.
fn svg_size(svg: &Path) -> (u32, u32) {
    let text = std::fs::read_to_string(svg).unwrap();
    let attr = |name: &str| -> u32 {
        let key = format!("{name}=\"");
        let at = text.find(&key).unwrap() + key.len();
        text[at..].split('"').next().unwrap().parse().unwrap()
    };
    (attr("width"), attr("height"))
}

/// Width, height and the share of pixels that are not white.
fn png_facts(png_path: &Path) -> (u32, u32, f64) {
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(png_path).unwrap(),
    ));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(
        info.color_type,
        png::ColorType::Rgb,
        "{}",
        png_path.display()
    );
    let px = &buf[..info.buffer_size()];
    let inked = px
        .chunks_exact(3)
        .filter(|p| p.iter().any(|&c| c < 250))
        .count();
    (
        info.width,
        info.height,
        inked as f64 / (px.len() / 3) as f64,
    )
}

#[test]
fn every_figure_is_written_as_svg_and_png_of_one_width() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("figures_png");
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["experiment", "--figure", "7", "--duration", "1", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let mut figures = vec!["fig7".to_string()];
    for run in ["fig7-pb", "fig7-pbafc"] {
        for f in ["tracking", "error", "torque"] {
            figures.push(format!("{run}/{f}"));
        }
    }
    figures.push("fig7-pbafc/friction".into());
    for f in &figures {
        let svg = dir.join(format!("{f}.svg"));
        let png = dir.join(format!("{f}.png"));
        assert!(
            stdout.contains(&png.display().to_string()),
            "{f}.png not reported: {stdout}"
        );
        let (w, h) = svg_size(&svg);
        let (pw, ph, inked) = png_facts(&png);
        assert_eq!((w, pw), (1200, 1200), "{f}");
        assert_eq!(ph, h, "{f}: PNG {ph} px tall, SVG {h}");
        assert!(
            (0.02..0.6).contains(&inked),
            "{f}: {:.1} % of the pixels drawn",
            inked * 1e2
        );
    }
}
