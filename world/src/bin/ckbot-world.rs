//! The world as a standalone process: `ckbot-world <spec-json | @file>`.
//! The launcher normally starts it as `ckbot world ...`; both run [`world::process::run`].

fn main() -> anyhow::Result<()> {
    bus::process::die_with_parent();
    let arg = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: ckbot-world <spec-json | @file>"))?;
    let spec: world::process::WorldSpec = bus::process::read_spec(&arg)?;
    bus::process::init_logging(&spec.ctx, "world")?;
    world::process::run(spec)
}
