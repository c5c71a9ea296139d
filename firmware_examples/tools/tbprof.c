/*
 * QEMU TCG plugin (plugin API 4): how many times each translation block ran
 * between the entry of the function at `begin` and the entry of the function
 * at `end`, written at exit to `out` as lines "PC INSNS RUNS" (hex PC, the
 * block's instruction count, its executions). Deterministic, like icount.c,
 * whose marker handling it shares; `profile-instructions.sh` turns it into
 * instruction shares per function and source line.
 *
 *   gcc -O2 -shared -fPIC -o libtbprof.so tbprof.c
 *   qemu-system-... -plugin ./libtbprof.so,begin=0x...,end=0x...,out=FILE -d plugin ...
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qemu_plugin_api.h"

__attribute__((visibility("default"))) int qemu_plugin_version = 4;

static uint64_t begin_pc, end_pc;
static int running, done;
static char out_path[4096] = "tbprof.txt";

/* One translation of a block (a block translated twice has two records). */
struct block {
    uint64_t pc, insns, runs;
    struct block *next;
};
static struct block *blocks;

static void on_exec(unsigned int vcpu, void *udata) {
    struct block *b = udata;
    (void)vcpu;
    if (b->pc == begin_pc && !running && !done) running = 1;
    if (b->pc == end_pc && running) {
        running = 0;
        done = 1;
    }
    if (running) b->runs++;
}

static void on_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    (void)id;
    struct block *b = calloc(1, sizeof *b);
    if (!b) return;
    b->pc = qemu_plugin_tb_vaddr(tb);
    b->insns = qemu_plugin_tb_n_insns(tb);
    b->next = blocks;
    blocks = b;
    qemu_plugin_register_vcpu_tb_exec_cb(tb, on_exec, QEMU_PLUGIN_CB_NO_REGS, b);
}

static void on_atexit(qemu_plugin_id_t id, void *p) {
    (void)id;
    (void)p;
    FILE *f = fopen(out_path, "w");
    if (!f) {
        fprintf(stderr, "tbprof: cannot write %s\n", out_path);
        return;
    }
    if (!done) fprintf(stderr, "tbprof: markers not reached\n");
    for (struct block *b = blocks; b; b = b->next)
        if (b->runs) fprintf(f, "%" PRIx64 " %" PRIu64 " %" PRIu64 "\n", b->pc, b->insns, b->runs);
    fclose(f);
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc, char **argv) {
    (void)info;
    for (int i = 0; i < argc; i++)
        if (strncmp(argv[i], "out=", 4) == 0) snprintf(out_path, sizeof out_path, "%s", argv[i] + 4);
    if (marker_args(argc, argv, &begin_pc, &end_pc)) {
        fprintf(stderr, "tbprof: give begin=ADDR,end=ADDR[,out=FILE]\n");
        return -1;
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_trans);
    qemu_plugin_register_atexit_cb(id, on_atexit, NULL);
    return 0;
}
