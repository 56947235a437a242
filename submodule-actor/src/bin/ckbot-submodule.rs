//! One cluster's submodule controller as a standalone process:
//! `ckbot-submodule <spec-json | @file>`. The launcher normally starts it as
//! `ckbot submodule ...`; both run [`submodule_actor::process::run`].

fn main() -> anyhow::Result<()> {
    bus::process::die_with_parent();
    let arg = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: ckbot-submodule <spec-json | @file>"))?;
    let spec: submodule_actor::process::SubmoduleSpec = bus::process::read_spec(&arg)?;
    bus::process::init_logging(&spec.ctx, "submodule")?;
    submodule_actor::process::run(spec)
}
