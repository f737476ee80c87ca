//! `emerald-wgpu plot`: PNG curves of one run or several overlaid.

use crate::PlotArgs;
use emerald_wgpu::{Error, Result};

pub fn run(a: PlotArgs) -> Result<()> {
    let out = match (a.out, &a.run_dir[..]) {
        (Some(o), _) => o,
        (None, [one]) => one.join("curves.png"),
        (None, _) => {
            return Err(Error::Invalid(
                "plot: give --out FILE.png to overlay several runs".into(),
            ));
        }
    };
    if a.learning {
        emerald_wgpu::trainer::plot_learning(&a.run_dir, &out)?;
    } else {
        emerald_wgpu::trainer::plot(&a.run_dir, &out)?;
    }
    println!("{}", out.display());
    Ok(())
}
