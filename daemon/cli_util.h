/* Option parsing for the slfm subcommands: long options (--name value, --name=value), optional short
 * aliases, typed values checked in full ("--iters 3x" is an error), unknown options rejected with the
 * command's name. Positional arguments are collected in order. */
#ifndef SLFM_DAEMON_CLI_UTIL_H
#define SLFM_DAEMON_CLI_UTIL_H

#include <stdbool.h>

typedef enum {
    CLI_FLAG,    /* bool, no value */
    CLI_STRING,  /* const char * */
    CLI_INT,     /* int */
    CLI_DOUBLE,  /* double (finite) */
} cli_kind;

typedef struct {
    const char *name;   /* long name without "--" */
    char short_name;    /* 0 if none */
    cli_kind kind;
    void *target;       /* bool*, const char**, int*, double* */
    const char *help;
    bool seen;          /* set by the parser */
} cli_option;

typedef struct {
    const char *command;      /* "psf" */
    const char *usage;        /* one line: "--preset P -o psf.tif" */
    cli_option *options;      /* terminated by an entry with name == NULL */
    int min_positional, max_positional;
    const char *positional[8];/* filled in order */
    int npositional;
} cli_spec;

/* Returns 0, or prints one line "slfm <cmd>: <problem>" plus the usage to stderr and returns 2.
 * "--help" prints the full help to stdout and returns 1 (the caller exits 0). */
int cli_parse(cli_spec *spec, int argc, char **argv);

/* Prints "slfm <cmd>: <message>" and the library's error, returns 1 (the exit code for failures). */
int cli_fail(const char *command, const char *what);

bool cli_option_seen(const cli_spec *spec, const char *name);

/* "LO:HI", or one value for both, into lo and hi: 0 < LO <= HI finite (zero_ok: 0 <= LO); else -1 with an
 * error naming the option `name` and the argument. */
int cli_parse_range(const char *arg, const char *name, bool zero_ok, double *lo, double *hi);

/* The 1-minute load average (/proc/loadavg), -1 where unreadable: benchmarks print it, since timings on a
 * shared host depend on it. */
double cli_load_average(void);

#endif
