/*
 * main.c - the radbake command line: dispatches to a subcommand.
 */
#include "bake.h"
#include "cli.h"

#include <stdio.h>
#include <string.h>

#define RADBAKE_VERSION "0.1.0"

static void usage(FILE *f)
{
    fprintf(f,
            "usage: radbake COMMAND [options]\n"
            "\n"
            "commands:\n"
            "  bake SCENE -o OUTDIR [options]\n"
            "                 bake lightmaps (radbake bake --help for the options)\n"
            "  inspect SCENE [--light X,Y,Z,R,G,B]... [--json] [--threads N]\n"
            "                 load a scene, build its BSP, portals and PVS, print statistics\n"
            "  help           this text\n"
            "  version        print the version\n"
            "\n"
            "Scenes: Wavefront .obj (+ .mtl). See README.md and docs/.\n");
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        usage(stderr);
        return CLI_EXIT_USAGE;
    }
    const char *cmd = argv[1];
    if (!strcmp(cmd, "bake"))
        return cmd_bake(argc - 1, argv + 1);
    if (!strcmp(cmd, "inspect"))
        return cmd_inspect(argc - 1, argv + 1);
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
