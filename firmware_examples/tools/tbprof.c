/*
 * QEMU TCG plugin (plugin API 4): how many times each translation block ran
 * between the entry of the function at `begin` and the entry of the function
 * at `end`, written at exit to `out` as lines "PC INSNS RUNS" (hex PC, the
 * block's instruction count, its executions). Deterministic, like icount.c,
 * whose marker handling it shares; `profile-instructions.sh` turns it into
 * instruction shares per function and source line.
 *
 * With `lo`, `hi` and `sites`, also the instructions per call site of the
 * function at [lo, hi) (a generated `kernel::run`, whose blocks are the code
 * between its calls): each block's go to the last instruction of the latest
 * block that ran inside it, i.e. the call in progress, written to `sites` as
 * lines "SITE INSNS"; `profile-layers.sh` turns them into layers.
 *
 *   gcc -O2 -shared -fPIC -o libtbprof.so tbprof.c
 *   qemu-system-... -plugin ./libtbprof.so,begin=0x...,end=0x...,out=FILE[,lo=0x...,hi=0x...,sites=FILE] -d plugin ...
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qemu_plugin_api.h"

__attribute__((visibility("default"))) int qemu_plugin_version = 4;

static uint64_t begin_pc, end_pc, lo, hi, site;
static int running, done;
static char out_path[4096] = "tbprof.txt", sites_path[4096];

/* One translation of a block (a block translated twice has two records):
 * its address, instructions, executions and the address of its last one. */
struct block {
    uint64_t pc, insns, runs, last;
    struct block *next;
};
static struct block *blocks;

/* Open-addressed table of call sites (a kernel has a few thousand). */
#define SITES 65536
static uint64_t site_keys[SITES], site_insns[SITES];

static void add_site(uint64_t key, uint64_t n) {
    uint64_t h = (key >> 2) % SITES;
    for (uint64_t probes = 0; probes < SITES; probes++, h = (h + 1) % SITES) {
        if (site_keys[h] == key || site_keys[h] == 0) {
            site_keys[h] = key;
            site_insns[h] += n;
            return;
        }
    }
}

static void on_exec(unsigned int vcpu, void *udata) {
    struct block *b = udata;
    (void)vcpu;
    if (b->pc == begin_pc && !running && !done) running = 1;
    if (b->pc == end_pc && running) {
        running = 0;
        done = 1;
    }
    if (!running) return;
    b->runs++;
    if (hi > lo) {
        if (b->pc >= lo && b->pc < hi) site = b->last;
        add_site(site ? site : 1, b->insns);
    }
}

static void on_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    (void)id;
    struct block *b = calloc(1, sizeof *b);
    if (!b) return;
    size_t n = qemu_plugin_tb_n_insns(tb);
    b->pc = qemu_plugin_tb_vaddr(tb);
    b->insns = n;
    b->last = n ? qemu_plugin_insn_vaddr(qemu_plugin_tb_get_insn(tb, n - 1)) : b->pc;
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
    if (!sites_path[0]) return;
    f = fopen(sites_path, "w");
    if (!f) {
        fprintf(stderr, "tbprof: cannot write %s\n", sites_path);
        return;
    }
    for (uint64_t i = 0; i < SITES; i++)
        if (site_keys[i]) fprintf(f, "%" PRIx64 " %" PRIu64 "\n", site_keys[i], site_insns[i]);
    fclose(f);
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc, char **argv) {
    (void)info;
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "out=", 4) == 0) snprintf(out_path, sizeof out_path, "%s", argv[i] + 4);
        if (strncmp(argv[i], "sites=", 6) == 0) snprintf(sites_path, sizeof sites_path, "%s", argv[i] + 6);
        if (strncmp(argv[i], "lo=", 3) == 0) lo = strtoull(argv[i] + 3, NULL, 0);
        if (strncmp(argv[i], "hi=", 3) == 0) hi = strtoull(argv[i] + 3, NULL, 0);
    }
    if (marker_args(argc, argv, &begin_pc, &end_pc) || (sites_path[0] && hi <= lo)) {
        fprintf(stderr, "tbprof: give begin=ADDR,end=ADDR[,out=FILE][,lo=ADDR,hi=ADDR,sites=FILE]\n");
        return -1;
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_trans);
    qemu_plugin_register_atexit_cb(id, on_atexit, NULL);
    return 0;
}
