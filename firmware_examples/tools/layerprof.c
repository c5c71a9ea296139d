/*
 * QEMU TCG plugin (plugin API 4): guest instructions per layer call of a
 * generated kernel. Between the entries of the functions at `begin` and
 * `end`, each executed translation block's instructions go to the call site
 * in progress: the last instruction of the latest block that ran inside
 * [lo, hi) (the generated `kernel::run`, whose blocks are the code between
 * its calls of runtime kernels). Written at exit to `out` as lines "SITE
 * INSNS" (hex address, count); `profile-layers.sh` turns them into layers.
 * Deterministic, like icount.c.
 *
 *   gcc -O2 -shared -fPIC -o liblayerprof.so layerprof.c
 *   qemu-system-... -plugin ./liblayerprof.so,begin=0x...,end=0x...,lo=0x...,hi=0x...,out=FILE -d plugin ...
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qemu_plugin_api.h"

__attribute__((visibility("default"))) int qemu_plugin_version = 4;

static uint64_t begin_pc, end_pc, lo, hi, site;
static int running, done;
static char out_path[4096] = "layerprof.txt";

/* Open-addressed table of call sites; a kernel has a few thousand. */
#define SITES 65536
static uint64_t keys[SITES], counts[SITES];

static void add(uint64_t key, uint64_t n) {
    uint64_t h = (key >> 2) % SITES;
    for (uint64_t probes = 0; probes < SITES; probes++, h = (h + 1) % SITES) {
        if (keys[h] == key || keys[h] == 0) {
            keys[h] = key;
            counts[h] += n;
            return;
        }
    }
}

/* One translation of a block: its address, instructions and the address of its last one. */
struct block {
    uint64_t pc, insns, last;
};

static void on_exec(unsigned int vcpu, void *udata) {
    struct block *b = udata;
    (void)vcpu;
    if (b->pc == begin_pc && !running && !done) running = 1;
    if (b->pc == end_pc && running) {
        running = 0;
        done = 1;
    }
    if (!running) return;
    if (b->pc >= lo && b->pc < hi) site = b->last;
    add(site ? site : 1, b->insns);
}

static void on_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    (void)id;
    struct block *b = calloc(1, sizeof *b);
    if (!b) return;
    size_t n = qemu_plugin_tb_n_insns(tb);
    b->pc = qemu_plugin_tb_vaddr(tb);
    b->insns = n;
    b->last = n ? qemu_plugin_insn_vaddr(qemu_plugin_tb_get_insn(tb, n - 1)) : b->pc;
    qemu_plugin_register_vcpu_tb_exec_cb(tb, on_exec, QEMU_PLUGIN_CB_NO_REGS, b);
}

static void on_atexit(qemu_plugin_id_t id, void *p) {
    (void)id;
    (void)p;
    FILE *f = fopen(out_path, "w");
    if (!f) {
        fprintf(stderr, "layerprof: cannot write %s\n", out_path);
        return;
    }
    if (!done) fprintf(stderr, "layerprof: markers not reached\n");
    for (uint64_t i = 0; i < SITES; i++)
        if (keys[i]) fprintf(f, "%" PRIx64 " %" PRIu64 "\n", keys[i], counts[i]);
    fclose(f);
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc, char **argv) {
    (void)info;
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "out=", 4) == 0) snprintf(out_path, sizeof out_path, "%s", argv[i] + 4);
        if (strncmp(argv[i], "lo=", 3) == 0) lo = strtoull(argv[i] + 3, NULL, 0);
        if (strncmp(argv[i], "hi=", 3) == 0) hi = strtoull(argv[i] + 3, NULL, 0);
    }
    if (marker_args(argc, argv, &begin_pc, &end_pc) || hi <= lo) {
        fprintf(stderr, "layerprof: give begin=ADDR,end=ADDR,lo=ADDR,hi=ADDR[,out=FILE]\n");
        return -1;
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_trans);
    qemu_plugin_register_atexit_cb(id, on_atexit, NULL);
    return 0;
}
