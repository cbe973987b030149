//! `modrob model`: synthesize the model of an assembly and print it (table or `--json`).
//! Also the assembly arguments shared by `dynamics`, `urdf` and `bench dynamics`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use protocol::record::{JointType, ModuleRecord};

use modrob_model::json::ModelJson;
use modrob_model::{Model, SynthesisOptions};

/// Which assembly of which characterization file.
#[derive(Debug, Clone, clap::Args)]
pub struct AssemblyArgs {
    /// Characterization file (TOML); default: the bundled LWA-4P file.
    #[arg(long)]
    pub modules: Option<PathBuf>,
    /// Assembly name in that file, e.g. I.
    #[arg(long)]
    pub assembly: String,
    /// Warn instead of refusing when the D-H table does not reproduce the module chain
    /// within 1e-6·L (axes within the guard of parallel without being parallel).
    #[arg(long)]
    pub allow_inconsistent: bool,
}

impl AssemblyArgs {
    /// The characterization file path.
    pub fn modules_path(&self) -> PathBuf {
        self.modules.clone().unwrap_or_else(default_modules)
    }

    /// Records through encode → decode (as on the real arm), and the synthesized model.
    pub fn load(&self) -> anyhow::Result<(Vec<ModuleRecord>, Model)> {
        let path = self.modules_path();
        let file = modrob_records::characterization::CharacterizationFile::load(&path)
            .with_context(|| format!("loading {}", path.display()))?;
        let records = file.assembly(&self.assembly).with_context(|| {
            format!("loading assembly {} from {}", self.assembly, path.display())
        })?;
        let opts = SynthesisOptions {
            warn_on_inconsistency: self.allow_inconsistent,
            plausibility: file.plausibility(),
        };
        let model = Model::from_records(&records, &opts)
            .with_context(|| format!("synthesizing assembly {}", self.assembly))?;
        for w in model.warnings() {
            eprintln!("warning: {w}");
        }
        Ok((records, model))
    }
}

/// The bundled LWA-4P characterization file.
pub fn default_modules() -> PathBuf {
    modrob_records::default_modules()
}

#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    #[command(flatten)]
    pub asm: AssemblyArgs,
    /// Machine-readable output: {"assembly","joints","base","dh","bodies","tool"}.
    #[arg(long)]
    pub json: bool,
}

fn fmt4(m: &[[f64; 4]; 4]) -> String {
    m.iter()
        .map(|r| {
            format!(
                "  [{:>10.6} {:>10.6} {:>10.6} {:>10.6}]",
                r[0], r[1], r[2], r[3]
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

pub fn run(args: ModelArgs) -> anyhow::Result<ExitCode> {
    let (_, model) = args.asm.load()?;
    let j = ModelJson::new(&args.asm.assembly, &model);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!("assembly {}: {} joints", j.assembly, j.joints);
    println!(
        "base B (D-H frame 0 in the world frame):\n{}",
        fmt4(&j.base)
    );
    println!(
        "extended D-H table (m, rad); A = Tz(-p) Rz(gamma + q) Tx(a) Rx(alpha) Tz(n), d = n_prev - p:"
    );
    println!(
        "  {:>2} {:<9} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "i", "joint", "a", "alpha", "d", "gamma", "p", "n"
    );
    for (i, r) in model.dh().iter().enumerate() {
        let kind = match r.joint {
            JointType::Revolute => "revolute",
            JointType::Prismatic => "prismatic",
        };
        println!(
            "  {:>2} {:<9} {:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>10.6}",
            i + 1,
            kind,
            r.a,
            r.alpha,
            r.d,
            r.gamma,
            r.p,
            r.n
        );
    }
    println!(
        "bodies i = 1..N, named by the modules they are made of (in D-H frame i; CoM m, inertia about the CoM kg m^2; rotor k_r^2 I_m of joint i):"
    );
    for (i, (b, jt)) in j.bodies.iter().zip(model.joints()).enumerate() {
        let ic = &b.inertia_com;
        let modules = model
            .body_modules()
            .get(i + 1)
            .map(|m| m.join("+"))
            .unwrap_or_default();
        println!(
            "  {:>2} {:<18} m {:>8.4}  com [{:>9.5} {:>9.5} {:>9.5}]  I [{:.3e} {:.3e} {:.3e} | {:.3e} {:.3e} {:.3e}]  rotor {:.4}",
            i + 1,
            modules,
            b.mass,
            b.com[0],
            b.com[1],
            b.com[2],
            ic[0][0],
            ic[1][1],
            ic[2][2],
            ic[0][1],
            ic[0][2],
            ic[1][2],
            jt.rotor
        );
    }
    println!("tool frame in D-H frame N:\n{}", fmt4(&j.tool));
    Ok(ExitCode::SUCCESS)
}
