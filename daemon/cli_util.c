#include "daemon/cli_util.h"

#include "recon/error.h"

#include <errno.h>
#include <math.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void print_help(const cli_spec *spec, FILE *out)
{
    fprintf(out, "usage: slfm %s %s\n", spec->command, spec->usage);
    for (const cli_option *o = spec->options; o && o->name; o++) {
        char left[64];
        const char *arg = o->kind == CLI_FLAG ? "" : o->kind == CLI_STRING ? " S" : o->kind == CLI_INT ? " N" : " X";
        if (o->short_name)
            snprintf(left, sizeof left, "-%c, --%s%s", o->short_name, o->name, arg);
        else
            snprintf(left, sizeof left, "    --%s%s", o->name, arg);
        fprintf(out, "  %-28s %s\n", left, o->help ? o->help : "");
    }
}

static int usage_error(const cli_spec *spec, const char *fmt, const char *a, const char *b)
{
    fprintf(stderr, "slfm %s: ", spec->command);
    fprintf(stderr, fmt, a, b);
    fprintf(stderr, "\nusage: slfm %s %s (see --help)\n", spec->command, spec->usage);
    return 2;
}

static int set_value(const cli_spec *spec, cli_option *o, const char *value)
{
    char *end = NULL;
    errno = 0;
    switch (o->kind) {
    case CLI_FLAG: *(bool *)o->target = true; break;
    case CLI_STRING: *(const char **)o->target = value; break;
    case CLI_INT: {
        long v = strtol(value, &end, 10);
        if (errno || end == value || *end || v < INT_MIN || v > INT_MAX)
            return usage_error(spec, "--%s: '%s' is not an integer", o->name, value);
        *(int *)o->target = (int)v;
        break;
    }
    case CLI_DOUBLE: {
        double v = strtod(value, &end);
        if (errno || end == value || *end || !isfinite(v))
            return usage_error(spec, "--%s: '%s' is not a finite number", o->name, value);
        *(double *)o->target = v;
        break;
    }
    }
    o->seen = true;
    return 0;
}

int cli_parse(cli_spec *spec, int argc, char **argv)
{
    spec->npositional = 0;
    bool only_positional = false;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!only_positional && strcmp(a, "--") == 0) {
            only_positional = true;
            continue;
        }
        if (!only_positional && (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0)) {
            print_help(spec, stdout);
            return 1;
        }
        if (only_positional || a[0] != '-' || a[1] == '\0') {
            if (spec->npositional >= spec->max_positional ||
                spec->npositional >= (int)(sizeof spec->positional / sizeof spec->positional[0]))
                return usage_error(spec, "unexpected argument '%s'%s", a, "");
            spec->positional[spec->npositional++] = a;
            continue;
        }
        cli_option *match = NULL;
        const char *inline_value = NULL;
        if (a[1] == '-') {
            const char *name = a + 2;
            const char *eq = strchr(name, '=');
            size_t len = eq ? (size_t)(eq - name) : strlen(name);
            for (cli_option *o = spec->options; o && o->name; o++)
                if (strlen(o->name) == len && strncmp(o->name, name, len) == 0)
                    match = o;
            if (eq)
                inline_value = eq + 1;
        } else if (a[2] == '\0') {
            for (cli_option *o = spec->options; o && o->name; o++)
                if (o->short_name == a[1])
                    match = o;
        }
        if (!match)
            return usage_error(spec, "unknown option '%s'%s", a, "");
        if (match->kind == CLI_FLAG) {
            if (inline_value)
                return usage_error(spec, "option '--%s' takes no value%s", match->name, "");
            if (set_value(spec, match, NULL))
                return 2;
            continue;
        }
        const char *value = inline_value;
        if (!value) {
            if (i + 1 >= argc)
                return usage_error(spec, "option '%s' needs a value%s", a, "");
            value = argv[++i];
        }
        if (set_value(spec, match, value))
            return 2;
    }
    if (spec->npositional < spec->min_positional)
        return usage_error(spec, "missing %s%s",
                           spec->min_positional - spec->npositional == 1 ? "an input argument" : "input arguments",
                           "");
    return 0;
}

int cli_fail(const char *command, const char *what)
{
    const char *detail = slfm_error();
    if (what && *what && *detail)
        fprintf(stderr, "slfm %s: %s: %s\n", command, what, detail);
    else if (*detail)
        fprintf(stderr, "slfm %s: %s\n", command, detail);
    else
        fprintf(stderr, "slfm %s: %s\n", command, what ? what : "failed");
    return 1;
}

bool cli_option_seen(const cli_spec *spec, const char *name)
{
    for (const cli_option *o = spec->options; o && o->name; o++)
        if (strcmp(o->name, name) == 0)
            return o->seen;
    return false;
}

double cli_load_average(void)
{
    double l = -1;
    FILE *f = fopen("/proc/loadavg", "r");
    if (f) {
        if (fscanf(f, "%lf", &l) != 1)
            l = -1;
        fclose(f);
    }
    return l;
}

/* LO:HI or one value for both; zero_ok admits LO = 0 (a blur range), else 0 < LO (a photon range). */
int cli_parse_range(const char *arg, const char *name, bool zero_ok, double *lo, double *hi)
{
    char *end;
    *lo = strtod(arg, &end);
    if (end == arg)
        return slfm_fail("%s '%s': expected LO:HI or a single value", name, arg);
    if (*end == ':') {
        const char *b = end + 1;
        *hi = strtod(b, &end);
        if (end == b || *end)
            return slfm_fail("%s '%s': expected LO:HI", name, arg);
    } else if (*end) {
        return slfm_fail("%s '%s': expected LO:HI or a single value", name, arg);
    } else {
        *hi = *lo;
    }
    if (!(zero_ok ? *lo >= 0 : *lo > 0) || !(*hi >= *lo) || !isfinite(*hi))
        return slfm_fail("%s '%s': need %s LO <= HI", name, arg, zero_ok ? "0 <=" : "0 <");
    return 0;
}
