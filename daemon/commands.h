/* The slfm subcommands. Each returns the process exit code: 0 success, 1 failure (one line on stderr
 * naming the file and field), 2 usage error. One file per command: daemon/cmd_<name>.c. */
#ifndef SLFM_DAEMON_COMMANDS_H
#define SLFM_DAEMON_COMMANDS_H

typedef struct {
    const char *name;
    int (*run)(int argc, char **argv);
    const char *summary;
} slfm_command;

int cmd_metrics(int argc, char **argv);
int cmd_optics(int argc, char **argv);
int cmd_devices(int argc, char **argv);
int cmd_serve_mock(int argc, char **argv);
int cmd_recon(int argc, char **argv);
int cmd_bench(int argc, char **argv);
/* slfm bench trained (daemon/cmd_bench_trained.c), reached through cmd_bench. */
int cmd_bench_trained(int argc, char **argv);
/* slfm train --finetune-axial (daemon/cmd_train_axial.c), reached through cmd_train. */
int cmd_train_axial(int argc, char **argv);
int cmd_motion(int argc, char **argv);
int cmd_train_twnet(int argc, char **argv);
int cmd_eval_motion(int argc, char **argv);
int cmd_bench_trade(int argc, char **argv); /* slfm bench trade (daemon/cmd_bench_trade.c) */
int cmd_bench_rl(int argc, char **argv);    /* slfm bench rl (daemon/cmd_bench_rl.c) */
int cmd_psf(int argc, char **argv);
int cmd_predao(int argc, char **argv);
int cmd_recon_rl(int argc, char **argv); /* --method rl of cmd_recon */
int cmd_realign(int argc, char **argv);
int cmd_sim(int argc, char **argv);
int cmd_demo(int argc, char **argv);
int cmd_project(int argc, char **argv);
int cmd_train(int argc, char **argv);
int cmd_noise_estimate(int argc, char **argv);

/* The table, NULL-terminated (daemon/slfm.c). */
extern const slfm_command slfm_commands[];

#endif
