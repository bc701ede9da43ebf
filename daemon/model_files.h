/* The model files slfmd uses by default. A pipeline model setting (pipeline.serenet_model,
 * pipeline.twnet_model) of "auto" means the shipped model for the optics, <kind>-<preset>.safetensors
 * (kind "serenet" or "twnet"; e.g. serenet-63x-1.4.safetensors), where preset is the optics' preset or,
 * for custom optics, the preset whose optics they are over a sub-range of its planes at its z step
 * (both networks are convolutional along depth: slfmd --sim runs 21 of 63x-1.4's 101 planes), found in
 * the first of these directories that has it:
 *   $SLFM_MODELS_DIR                     (an operator's override)
 *   <source tree>/models                 (slfmd run from its build tree: build/daemon/slfmd)
 *   <prefix>/<datadir>/slfm/models       (an installed slfmd)
 * "" means none; anything else is a file path, used as given. */
#ifndef SLFM_DAEMON_MODEL_FILES_H
#define SLFM_DAEMON_MODEL_FILES_H

#include "daemon/api.h"
#include "daemon/config.h"
#include "daemon/modes.h"
#include "recon/optics.h"

#include <stdbool.h>
#include <stddef.h>

/* The preset whose models apply to the optics o (above), or NULL. */
const char *slfmd_model_preset(const slfm_optics *o);

/* Resolves `setting` for a model of `kind` and the optics o into out (capacity cap).
 * Returns true with the path when there is one (an explicit path is returned as given, whether or not
 * it exists: loading it reports the error); false with out "" otherwise, and then, if searched is not
 * NULL, a one-line description of what was looked for (capacity scap) for the status's reason. */
bool slfmd_model_resolve(const char *setting, const char *kind, const slfm_optics *o, char *out, size_t cap,
                         char *searched, size_t scap);

/* The speed/accuracy table (daemon/modes.h) for the configuration: acquisition.modes_table, where "auto"
 * means trade-<preset>.json in the models directories above, "" none, anything else a path.
 * slfmd_modes_table_load returns 1 with *t loaded (free with slfmd_modes_free) and its path in path,
 * 0 when there is none (*t empty), -1 when the file is bad (slfm_error() names the file, row and field). */
bool slfmd_modes_table_resolve(const slfmd_config *c, char *out, size_t cap);
int slfmd_modes_table_load(const slfmd_config *c, slfmd_mode_table *t, char *path, size_t cap);

/* The table's pick for "auto": the fastest row slfmd can run (whole SeReNet when a SeReNet model resolves;
 * RL at acquisition.rl_iterations) whose measured MS-SSIM meets acquisition.auto_target_ms_ssim, else the
 * best such row (*met false); *row (if not NULL) the row's index, -1 for none. SLFMD_MODE_AUTO when the
 * table has no runnable row. */
slfmd_mode slfmd_mode_pick_from_table(const slfmd_config *c, const slfmd_mode_table *t, bool *met, int *row);

/* What mode "auto" runs: the table's pick when a table resolves and loads (a bad table is reported on
 * stderr and ignored); otherwise SeReNet when a SeReNet model resolves, else Richardson-Lucy (the
 * accurate mode, which needs no weights). Other modes unchanged. */
slfmd_mode slfmd_mode_resolve_auto(const slfmd_config *c, slfmd_mode mode);

#endif
