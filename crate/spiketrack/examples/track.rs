//! The README's library example, line for line from `use` on (tests/readme/run.sh checks that the
//! two agree): the shipped default model tracks the 10 committed OTB_Man frames through the core's
//! per-frame loop. Run it from the repository root:
//!
//!     cargo run --release -p spiketrack --example track
use spiketrack::session::{Session, SessionConfig};
use spiketrack::{BBox, Frame, Mode, ModelConfig, PixelFormat, SiamRpn, Tracker};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let config = ModelConfig::from_json(include_str!("../../../models/default.json"))?;
    let weights = include_bytes!("../../../models/default.safetensors");
    let model = SiamRpn::load(config, weights)?;
    let mode = Mode::snn_on(model.config.snn.timesteps, model.config.snn.schedule);
    let mut session = Session::new(Tracker::new(model, mode)?, SessionConfig::default())?;
    session.select(BBox::new(69.0, 48.0, 26.0, 39.0))?; // x, y, w, h on the first frame
    let dir = "crate/spiketrack/tests/fixtures/frames/OTB_Man";
    for k in 1..=10 {
        let rgb = image::open(format!("{dir}/{k:04}.png"))?.to_rgb8();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let frame = Frame::new(rgb.as_raw(), w, h, PixelFormat::Rgb)?;
        let rec = session.frame(&frame, (k - 1) as f64 / 30.0)?;
        let mj = rec.energy_j * 1e3;
        println!("{:?} {:?} {mj:.3} mJ", rec.phase, rec.bbox);
    }
    Ok(())
}
