/*
 * main.c - the radbake command line: dispatches to a subcommand.
 */
#include "bakeopts.h"
#include "cli.h"
#include "remote.h"

#include <stdio.h>
#include <string.h>

#define RADBAKE_VERSION "0.2.0"

static void usage(FILE *f)
{
    fprintf(f,
            "usage: radbake COMMAND [options]   (radbake COMMAND --help for each)\n"
            "\n"
            "on this machine:\n"
            "  bake SCENE -o OUTDIR [options]   bake lightmaps: embedded coordinator + local workers\n"
            "  inspect SCENE [options]          BSP, portals and PVS statistics of a scene\n"
            "  light LEVEL.bsp [options]        light a compiled Quake level (after qbsp and vis)\n"
            "\n"
            "with a radbake-server (--server HOST:PORT or $RADBAKE_SERVER, default 127.0.0.1:7733):\n"
            "  submit SCENE [options] [--wait]  queue a bake; prints the job id\n"
            "  status [JOB]                     one job, or every job\n"
            "  list                             every job\n"
            "  workers                          the connected workers\n"
            "  watch JOB                        live progress until the job ends\n"
            "  fetch JOB -o OUTDIR              the outputs of a finished or stopped job\n"
            "  preview JOB -o FILE.png          render the current state of a bake\n"
            "  stop JOB                         finish now with the current solution\n"
            "  cancel JOB                       abandon a job (no outputs)\n"
            "  resume JOB [--threshold T]       continue from its checkpoint, or refine further\n"
            "  delete JOB                       remove a finished job and all it holds from the server\n"
            "\n"
            "  help, version\n"
            "\n"
            "Scenes: Wavefront .obj (+ .mtl), Quake .map. Exit status: 0 ok, 1 failure, 2 usage.\n");
}

typedef struct command {
    const char *name;
    int (*fn)(int, char **);
} command_t;

static const command_t commands[] = {
    {"bake", cmd_bake},       {"inspect", cmd_inspect}, {"light", cmd_light}, {"submit", cmd_submit}, {"status", cmd_status},
    {"list", cmd_list},       {"workers", cmd_workers}, {"watch", cmd_watch},   {"fetch", cmd_fetch},
    {"preview", cmd_preview}, {"stop", cmd_stop},       {"cancel", cmd_cancel}, {"resume", cmd_resume},
    {"delete", cmd_delete},
};

int main(int argc, char **argv)
{
    if (argc < 2) {
        usage(stderr);
        return CLI_EXIT_USAGE;
    }
    const char *cmd = argv[1];
    for (size_t i = 0; i < sizeof commands / sizeof commands[0]; i++)
        if (!strcmp(cmd, commands[i].name))
            return commands[i].fn(argc - 1, argv + 1);
    if (!strcmp(cmd, "help") || !strcmp(cmd, "--help") || !strcmp(cmd, "-h")) {
        usage(stdout);
        return 0;
    }
    if (!strcmp(cmd, "version") || !strcmp(cmd, "--version")) {
        printf("radbake %s\n", RADBAKE_VERSION);
        return 0;
    }
    fprintf(stderr, "radbake: unknown command '%s'\n", cmd);
    usage(stderr);
    return CLI_EXIT_USAGE;
}
