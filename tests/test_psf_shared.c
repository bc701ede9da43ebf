/* daemon/psf_shared.h at shutdown: a stage waiting for the PSF another stage is making must return
 * as soon as its own progress callback asks to cancel, not wait for the maker (which, in slfmd, the same
 * shutdown cancels only later, or which may be slow), and not make the PSF itself afterwards.
 * The maker is held at its first progress report until the waiter has returned; a waiter that ignored
 * its cancellation would wait forever (SIGALRM ends the test). */
#include "daemon/psf_shared.h"
#include "recon/error.h"
#include "tests/check.h"
#include "tests/core_test_util.h"

#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <unistd.h>

static atomic_bool maker_reported, release_maker, maker_cancel;
static atomic_int waiter_reports;
static slfm_optics optics;
static slfm_psf_options popt;
static char dir[1024];

static int maker_progress(void *ctx, double done, double total, const char *what)
{
    (void)ctx, (void)done, (void)total, (void)what;
    atomic_store(&maker_reported, true);
    while (!atomic_load(&release_maker))
        test_sleep_ms(5);
    return atomic_load(&maker_cancel) ? 1 : 0;
}

static int waiter_progress(void *ctx, double done, double total, const char *what)
{
    (void)ctx, (void)done, (void)total, (void)what;
    atomic_fetch_add(&waiter_reports, 1);
    return 1; /* shutting down */
}

static int maker_rc;
static void *maker_main(void *arg)
{
    (void)arg;
    slfm_progress p = {maker_progress, NULL};
    const slfm_psf *psf = NULL;
    bool cached;
    maker_rc = slfmd_psf_acquire(&optics, &popt, dir, &p, &psf, &cached, NULL, 0);
    slfmd_psf_release(psf);
    return NULL;
}

static void on_alarm(int sig)
{
    (void)sig;
    static const char msg[] = "test_psf_shared: the waiter did not return on its cancellation\n";
    ssize_t w = write(2, msg, sizeof msg - 1);
    (void)w;
    _exit(1);
}

int main(void)
{
    signal(SIGALRM, on_alarm);
    alarm(60);
    char *tmp = test_tmpdir("psf-shared");
    snprintf(dir, sizeof dir, "%s/psf", tmp);
    CHECK_INT(slfm_optics_preset("test", &optics), 0);
    slfm_psf_options_default(&popt);

    pthread_t maker;
    pthread_create(&maker, NULL, maker_main, NULL);
    while (!atomic_load(&maker_reported))
        test_sleep_ms(5);

    /* The maker is busy with the PSF: a cancelled waiter returns without it. */
    slfm_progress p = {waiter_progress, NULL};
    const slfm_psf *psf = (const slfm_psf *)&optics;
    bool cached = true;
    int rc = slfmd_psf_acquire(&optics, &popt, dir, &p, &psf, &cached, NULL, 0);
    CHECK_INT(rc, -1);
    CHECK(psf == NULL);
    CHECK(strstr(slfm_error(), "cancelled") != NULL);
    CHECK_INT(atomic_load(&waiter_reports), 1);

    /* The maker is cancelled too: nothing is cached, no PSF is left behind. */
    atomic_store(&maker_cancel, true);
    atomic_store(&release_maker, true);
    pthread_join(maker, NULL);
    CHECK_INT(maker_rc, -1);
    CHECK(access(dir, F_OK) != 0 || rmdir(dir) == 0); /* empty if it exists */
    slfmd_psf_shared_clear();

    alarm(0);
    test_rm_rf(tmp);
    free(tmp);
    return check_exit();
}
