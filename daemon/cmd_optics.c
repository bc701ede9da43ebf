/* slfm optics: resolve a preset and/or a JSON config into a validated configuration and print it. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "recon/optics.h"
#include "recon/views.h"

#include <stdio.h>
#include <stdlib.h>

int cmd_optics(int argc, char **argv)
{
    const char *preset = "63x-1.4", *config = NULL;
    bool views = false;
    cli_option options[] = {
        {"preset", 'p', CLI_STRING, &preset, "preset name (63x-1.4, 20x-0.5, 25x-1.05, test)", false},
        {"config", 'c', CLI_STRING, &config, "JSON file whose fields override the preset", false},
        {"views", 0, CLI_FLAG, &views, "also list the selected views in channel order", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "optics", .usage = "[--preset P] [--config F.json] [--views]",
                     .options = options, .max_positional = 0};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    slfm_optics o;
    if (slfm_optics_preset(preset, &o) != 0)
        return cli_fail("optics", NULL);
    if (config && slfm_optics_load(config, &o) != 0)
        return cli_fail("optics", NULL);
    char *json = slfm_optics_to_json(&o);
    if (!json)
        return cli_fail("optics", NULL);
    printf("%s\n", json);
    free(json);
    if (views) {
        int n = slfm_views_select(o.nnum, o.view_radius, NULL, 0);
        slfm_view *v = malloc(sizeof *v * (size_t)n);
        if (!v)
            return cli_fail("optics", "out of memory");
        slfm_views_select(o.nnum, o.view_radius, v, n);
        for (int i = 0; i < n; i++)
            printf("%d%c", v[i].index, i + 1 < n ? ' ' : '\n');
        free(v);
    }
    return 0;
}
