/*
 * QEMU TCG plugin (plugin API 4, qemu-system 10): counts the guest
 * instructions executed between the entry of the function at `begin` and the
 * entry of the function at `end` (the images call two marker functions around
 * one inference), deterministically, at translation-block granularity.
 *
 *   gcc -O2 -shared -fPIC -o libicount.so icount.c
 *   qemu-system-... -plugin ./libicount.so,begin=0x...,end=0x... -d plugin ...
 *
 * The API entry points it uses are declared in qemu_plugin_api.h (no QEMU headers needed).
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qemu_plugin_api.h"

__attribute__((visibility("default"))) int qemu_plugin_version = 4;

static uint64_t begin_pc, end_pc;
static uint64_t total, at_begin, counted;
static int running, done;

/* userdata packs the block's instruction count and whether it starts a marker. */
#define MARK_BEGIN (1ull << 62)
#define MARK_END (1ull << 63)

static void on_exec(unsigned int vcpu, void *udata) {
    uint64_t d = (uint64_t)(uintptr_t)udata;
    (void)vcpu;
    if ((d & MARK_BEGIN) && !running && !done) {
        running = 1;
        at_begin = total;
    }
    if ((d & MARK_END) && running) {
        running = 0;
        done = 1;
        counted = total - at_begin;
        char buf[128];
        snprintf(buf, sizeof buf, "icount: %" PRIu64 " guest instructions between begin and end\n", counted);
        qemu_plugin_outs(buf);
    }
    total += d & ~(MARK_BEGIN | MARK_END);
}

static void on_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    (void)id;
    uint64_t pc = qemu_plugin_tb_vaddr(tb);
    uint64_t d = qemu_plugin_tb_n_insns(tb);
    if (pc == begin_pc) d |= MARK_BEGIN;
    if (pc == end_pc) d |= MARK_END;
    qemu_plugin_register_vcpu_tb_exec_cb(tb, on_exec, QEMU_PLUGIN_CB_NO_REGS, (void *)(uintptr_t)d);
}

static void on_atexit(qemu_plugin_id_t id, void *p) {
    (void)id;
    (void)p;
    if (!done) {
        char buf[128];
        snprintf(buf, sizeof buf, "icount: markers not reached (%" PRIu64 " instructions in all)\n", total);
        qemu_plugin_outs(buf);
    }
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc, char **argv) {
    (void)info;
    if (marker_args(argc, argv, &begin_pc, &end_pc)) {
        fprintf(stderr, "icount: give begin=ADDR,end=ADDR\n");
        return -1;
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_trans);
    qemu_plugin_register_atexit_cb(id, on_atexit, NULL);
    return 0;
}
