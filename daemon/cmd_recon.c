/* slfm recon: reconstruct a realigned light field (views as TIFF pages) into a volume. A dispatcher on
 * --method: each method's command lives in its own file (rl: daemon/cmd_recon_rl.c). */
#include "daemon/commands.h"

#include <stdio.h>
#include <string.h>

int cmd_recon(int argc, char **argv)
{
    const char *method = NULL;
    for (int i = 1; i < argc; i++) {
        if ((strcmp(argv[i], "--method") == 0 || strcmp(argv[i], "-m") == 0) && i + 1 < argc)
            method = argv[i + 1];
        else if (strncmp(argv[i], "--method=", 9) == 0)
            method = argv[i] + 9;
        else if (strcmp(argv[i], "--help") == 0 && !method) {
            printf("usage: slfm recon --method rl [options] --psf psf.tif views.tif -o vol.ome.tif\n"
                   "  methods: rl (Richardson-Lucy with DAO/preDAO; slfm recon --method rl --help)\n");
            return 0;
        }
    }
    if (!method) {
        fprintf(stderr, "slfm recon: --method is required (rl)\n");
        return 2;
    }
    if (strcmp(method, "rl") == 0)
        return cmd_recon_rl(argc, argv);
    fprintf(stderr, "slfm recon: unknown --method '%s' (this build has: rl)\n", method);
    return 2;
}
