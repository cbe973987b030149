//! The update slot logic (`firmware::update`) on the simulated NOR flash, with a power cut at
//! every flash operation of a whole update (clear, streamed download, install request, the boot
//! decision's backup and install copies, the trial boot's confirm): after every cut the next
//! boot starts exactly one complete image, the old or the new one, and a retried update ends
//! with the new image confirmed.

use firmware::update::{
    self, BootOutcome, DfuWriter, IMAGE_OFFSET, ImageHeader, Mark, UpdateLayout,
};
use sim::assembly::{SIM_FLASH_SECTORS, SIM_UPDATE_LAYOUT, sim_program};
use sim::flash::{CutMode, SimFlash};

type Flash = SimFlash<8, 2048>;
const L: UpdateLayout = SIM_UPDATE_LAYOUT;
const OLD: u32 = 0x0100_0000;
const NEW: u32 = 0x0101_0000;

fn image(id: u32, len: usize) -> (ImageHeader, Vec<u8>) {
    let p = sim_program(id, len);
    let h = ImageHeader::for_program(0xA1D, 1, id, &p);
    let mut file = vec![0xFF; IMAGE_OFFSET as usize];
    file[..64].copy_from_slice(&h.to_bytes());
    file.extend_from_slice(&p);
    (h, file)
}

fn factory(old_len: usize) -> Flash {
    let mut f = Flash::new(SIM_FLASH_SECTORS);
    let (h, file) = image(OLD, old_len);
    update::write_image(&mut f, L.active, &h, &file[IMAGE_OFFSET as usize..]).unwrap();
    f
}

/// What the firmware's object dictionary does for stop → clear → download (7-byte SDO
/// segments) → start, then the reset: the boot decision and the new image's confirm.
/// Stops at the first flash error (the power cut).
fn run_update(f: &mut Flash, file: &[u8]) -> Result<Option<update::Boot>, String> {
    if !update::clear(f, &L).map_err(|e| e.to_string())? {
        return Err("clear refused".into());
    }
    let mut w = DfuWriter::default();
    w.begin(Some(file.len()), &L)
        .map_err(|e| format!("{e:?}"))?;
    let mut verified = None;
    let chunks: Vec<&[u8]> = file.chunks(7).collect();
    for (i, c) in chunks.iter().enumerate() {
        let last = i + 1 == chunks.len();
        verified = w
            .write(f, &L, i * 7, c, last)
            .map_err(|e| format!("{e:?}"))?;
    }
    if verified.is_none() {
        return Err("download did not verify".into());
    }
    update::request_install(f, &L)
        .map_err(|e| e.to_string())?
        .map_err(|e| e.to_string())?;
    let b = update::boot(f, &L).map_err(|e| e.to_string())?;
    if let Some(b) = b
        && b.trial
    {
        update::confirm(f, &L).map_err(|e| e.to_string())?;
    }
    Ok(b)
}

/// Boots after a power cut until the boot decision completes (it may need more than one power-on
/// if a cut is armed again — here it is not); returns the image started.
fn boot_after_cut(f: &mut Flash) -> update::Boot {
    f.power_on();
    let b = update::boot(f, &L)
        .expect("boot after the cut")
        .expect("the boot decision found no complete image");
    if b.trial {
        update::confirm(f, &L).unwrap();
    }
    b
}

fn active_is(f: &mut Flash, id: u32) -> bool {
    matches!(update::verify_slot(f, L.active), Ok(Ok(h)) if h.software_id == id)
}

#[test]
fn an_uncut_update_installs_confirms_and_keeps_the_old_image_as_backup() {
    let mut f = factory(3000);
    let (h, file) = image(NEW, 5000);
    let b = run_update(&mut f, &file).unwrap().unwrap();
    assert_eq!(b.image, h);
    assert!(b.trial);
    assert_eq!(b.outcome, BootOutcome::Installed);
    assert_eq!(
        update::read_log(&mut f, &L).unwrap().last,
        Some(Mark::Confirmed)
    );
    // Later boots run the new image as it is; the backup holds the old one.
    let again = update::boot(&mut f, &L).unwrap().unwrap();
    assert_eq!((again.image.software_id, again.trial), (NEW, false));
    assert!(matches!(update::verify_slot(&mut f, L.backup), Ok(Ok(h)) if h.software_id == OLD));
}

#[test]
fn a_trial_image_that_never_confirms_is_rolled_back() {
    let mut f = factory(3000);
    let (_, file) = image(NEW, 5000);
    update::clear(&mut f, &L).unwrap();
    let mut w = DfuWriter::default();
    w.begin(Some(file.len()), &L).unwrap();
    assert!(w.write(&mut f, &L, 0, &file, true).unwrap().is_some());
    update::request_install(&mut f, &L).unwrap().unwrap();
    let b = update::boot(&mut f, &L).unwrap().unwrap();
    assert_eq!((b.image.software_id, b.trial), (NEW, true));
    // No confirm (the image crashed): the next boot restores the old image.
    let b = update::boot(&mut f, &L).unwrap().unwrap();
    assert_eq!(b.image.software_id, OLD);
    assert_eq!(b.outcome, BootOutcome::RolledBack);
    assert!(!b.trial);
    assert!(active_is(&mut f, OLD));
}

#[test]
fn a_download_with_a_bad_program_crc_is_refused_and_nothing_is_installed() {
    let mut f = factory(3000);
    let (_, mut file) = image(NEW, 5000);
    file[IMAGE_OFFSET as usize + 1234] ^= 0x10;
    update::clear(&mut f, &L).unwrap();
    let mut w = DfuWriter::default();
    w.begin(Some(file.len()), &L).unwrap();
    let r = w.write(&mut f, &L, 0, &file, true);
    assert!(
        matches!(
            r,
            Err(update::DownloadError::Verify(
                update::ImageError::ProgramCrc { .. }
            ))
        ),
        "{r:?}"
    );
    // Start finds no valid image: no install mark, the old image boots.
    assert!(update::request_install(&mut f, &L).unwrap().is_err());
    let b = update::boot(&mut f, &L).unwrap().unwrap();
    assert_eq!((b.image.software_id, b.outcome), (OLD, BootOutcome::Normal));
}

#[test]
fn a_power_cut_at_every_flash_operation_leaves_one_complete_image_and_a_retry_succeeds() {
    let (_, file) = image(NEW, 6000);
    // Operations of one uncut update.
    let mut f = factory(4000);
    let before = f.ops();
    run_update(&mut f, &file).unwrap();
    let total = f.ops() - before;
    assert!(total > 1500, "{total} operations");
    let mut old_seen = 0;
    let mut new_seen = 0;
    for n in 0..=total {
        let mut f = factory(4000);
        f.cut_power_after(n, CutMode::Garbage { seed: n });
        let r = run_update(&mut f, &file);
        if n == total {
            assert!(r.is_ok(), "uncut at {n}: {r:?}");
            assert!(!f.is_dead());
        } else {
            assert!(
                r.is_err() && f.is_dead(),
                "cut after {n} ops did not hit: {r:?}"
            );
        }
        let b = boot_after_cut(&mut f);
        match b.image.software_id {
            OLD => old_seen += 1,
            NEW => new_seen += 1,
            other => panic!("cut after {n} ops: image {other:#x} booted"),
        }
        assert!(
            active_is(&mut f, b.image.software_id),
            "cut after {n} ops: active does not verify"
        );
        // The retry (a host repeating the update) ends with the new image confirmed.
        let r = run_update(&mut f, &file);
        assert!(r.is_ok(), "retry after the cut at {n}: {r:?}");
        let b = update::boot(&mut f, &L).unwrap().unwrap();
        assert_eq!(
            (b.image.software_id, b.trial),
            (NEW, false),
            "retry after the cut at {n}"
        );
    }
    // Both outcomes occur: cuts before the install boot the old image, after it the new one.
    assert!(
        old_seen > 500 && new_seen > 500,
        "old {old_seen}, new {new_seen}"
    );
}

#[test]
fn a_corrupted_active_slot_is_restored_from_the_backup_and_without_one_nothing_boots() {
    let mut f = factory(3000);
    let (_, file) = image(NEW, 5000);
    run_update(&mut f, &file).unwrap();
    // A bit of the running program lost (retention): its CRC fails, the backup (old) is restored.
    let a = (L.active.base + IMAGE_OFFSET + 100) as usize;
    f.bytes_mut()[a] ^= 0x04;
    let b = update::boot(&mut f, &L).unwrap().unwrap();
    assert_eq!(
        (b.image.software_id, b.outcome),
        (OLD, BootOutcome::Restored)
    );
    assert!(active_is(&mut f, OLD));
    // Both slots damaged: no image is started at all (so nothing can enable torque).
    let k = (L.backup.base + IMAGE_OFFSET + 7) as usize;
    f.bytes_mut()[a] ^= 0x04;
    f.bytes_mut()[k] ^= 0x80;
    assert_eq!(update::boot(&mut f, &L).unwrap(), None);
}
