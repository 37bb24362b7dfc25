//! The `note` command: records in a model file which splits fed a choice
//! made by a person, and what the choice was (the test split is for the
//! final answer only; `viewmap info --model` then flags a model that saw it).

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;

use viewmap::assets::Split;
use viewmap::segnet::Model;
use viewmap::segnet::file::SplitRecord;

#[derive(Args)]
pub struct NoteArgs {
    /// The model file (rewritten in place, atomically).
    #[arg(long)]
    model: PathBuf,
    /// What was chosen, on which figures, in a sentence.
    #[arg(long)]
    text: Option<String>,
    /// A split that fed training, selection or a choice (repeatable), e.g.
    /// `--saw test` for variants accepted or refused on test figures.
    #[arg(long, value_enum)]
    saw: Vec<Split>,
    /// A split the model was evaluated on, nothing chosen on it (repeatable).
    #[arg(long, value_enum)]
    evaluated: Vec<Split>,
}

pub fn run(args: NoteArgs) -> anyhow::Result<()> {
    if args.text.is_none() && args.saw.is_empty() && args.evaluated.is_empty() {
        bail!("nothing to record: give --text, --saw or --evaluated");
    }
    let mut model = Model::load(&args.model)?;
    let splits = model.splits.get_or_insert_with(|| SplitRecord {
        notes: vec![
            "record started by `viewmap note` (the file predates the record): its splits are as a person gave them"
                .into(),
        ],
        ..SplitRecord::default()
    });
    for &s in &args.saw {
        splits.saw(s);
    }
    for &s in &args.evaluated {
        splits.evaluated(s);
    }
    if let Some(text) = args.text
        && !splits.notes.contains(&text)
    {
        splits.notes.push(text);
    }
    model.save(&args.model)?;
    print!("{}: {}", args.model.display(), model.summary());
    Ok(())
}
