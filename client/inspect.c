/*
 * inspect.c - `radbake inspect SCENE`: runs the bake's geometry phases (load,
 * BSP, portals, PVS) and reports what it built and what each phase cost.
 */
#include "bake.h"
#include "bsp.h"
#include "cli.h"
#include "portal.h"
#include "pvs.h"
#include "rb.h"
#include "scene.h"

#include <getopt.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#define INSPECT_MAX_LIGHTS 4096

typedef struct inspect_result {
    scene_t *scene;
    bsp_t *bsp;
    portal_set_t *portals;
    pvs_t *pvs;
    double t_load, t_bsp, t_portals, t_pvs;
    int open_portals;
    int is_map;
    map_info_t map; /* .map levels */
} inspect_result_t;

static void inspect__progress(void *ud, int done, int total)
{
    (void)ud;
    cli_progress("pvs", done, total);
}

static void inspect__text(const inspect_result_t *r, const char *path)
{
    const scene_t *s = r->scene;
    const bsp_t *b = r->bsp;
    const scene_stats_t *st = &s->stats;
    printf("scene        %s\n", path);
    printf("polygons     %d (from %d faces: %d dropped, %d split, %d duplicates removed, %d coincident)\n",
           s->npolys, st->input_faces, st->dropped, st->split_faces, st->duplicates, st->coincident);
    if (r->is_map) {
        const map_info_t *m = &r->map;
        printf("map          %d entities, %d brushes: %d used, %d invalid, %d nonsolid (clip, trigger, ...)\n",
               m->entities, m->brushes, m->brushes_used, m->brushes_invalid, m->brushes_nonsolid);
        printf("csg          %d brush faces -> %d visible pieces, %d facing the outside removed%s\n",
               m->faces_brush, m->faces_csg, m->faces_outside, m->leaked ? " (LEAK: outside kept)" : "");
        printf("left out     %d brush entities (bake them with --entities)\n", m->left_total);
        for (int i = 0; i < m->nleft; i++)
            printf("             entity %d %s, %d brush%s (line %d)\n", m->left[i].entity, m->left[i].classname,
                   m->left[i].brushes, m->left[i].brushes == 1 ? "" : "es", m->left[i].line);
        printf("map time     parse %.3f s, csg %.3f s, outside flood %.3f s\n", m->t_parse, m->t_csg, m->t_flood);
    }
    printf("materials    %d\n", s->nmats);
    printf("lights       %d\n", s->nlights);
    printf("bounds       (%g %g %g) - (%g %g %g)\n", s->mins.x, s->mins.y, s->mins.z,
           s->maxs.x, s->maxs.y, s->maxs.z);
    printf("area         %g\n", scene_area(s));
    printf("bsp          %d nodes, %d planes, %d leaves (%d empty, %d solid), depth %d, %d splits\n",
           b->nnodes, b->nplanes, b->nleaves, r->portals->empty_leaves, r->portals->solid_leaves,
           b->stats.depth, b->stats.splits);
    printf("fragments    %d (area %g)\n", b->nfrags, bsp_frag_area(b));
    printf("portals      %d (%d open)\n", r->portals->n, r->open_portals);
    printf("pvs          %.1f leaves visible on average (%.1f%% of empty leaves), %zu bytes compressed\n",
           pvs_density(r->pvs, b),
           r->portals->empty_leaves ? 100.0 * pvs_density(r->pvs, b) / r->portals->empty_leaves : 0.0,
           r->pvs->row_offset[r->pvs->nleaves]);
    printf("memory       bsp %zu, portals %zu, pvs %zu bytes; peak rss %zu bytes\n", bsp_memory(b),
           portal_memory(r->portals), pvs_memory(r->pvs), rb_peak_rss());
    printf("time         load %.3f s, bsp %.3f s, portals %.3f s, pvs %.3f s\n", r->t_load, r->t_bsp,
           r->t_portals, r->t_pvs);
}

static void inspect__json(const inspect_result_t *r, const char *path)
{
    const scene_t *s = r->scene;
    const bsp_t *b = r->bsp;
    const scene_stats_t *st = &s->stats;
    json_t j;
    json_begin(&j, stdout);
    json_str(&j, "scene", path);
    json_int(&j, "polygons", s->npolys);
    json_obj(&j, "faces");
    json_int(&j, "input", st->input_faces);
    json_int(&j, "dropped", st->dropped);
    json_int(&j, "split", st->split_faces);
    json_int(&j, "duplicates", st->duplicates);
    json_int(&j, "coincident", st->coincident);
    json_close(&j);
    if (r->is_map) {
        const map_info_t *m = &r->map;
        json_obj(&j, "map");
        json_int(&j, "entities", m->entities);
        json_int(&j, "brushes", m->brushes);
        json_int(&j, "brushes_used", m->brushes_used);
        json_int(&j, "brushes_invalid", m->brushes_invalid);
        json_int(&j, "brushes_nonsolid", m->brushes_nonsolid);
        json_int(&j, "faces_brush", m->faces_brush);
        json_int(&j, "faces_csg", m->faces_csg);
        json_int(&j, "faces_outside", m->faces_outside);
        json_int(&j, "leaked", m->leaked);
        json_int(&j, "left_out_total", m->left_total);
        json_obj(&j, "left_out");
        for (int i = 0; i < m->nleft; i++) {
            char key[32];
            snprintf(key, sizeof key, "%d", m->left[i].entity);
            json_str(&j, key, m->left[i].classname);
        }
        json_close(&j);
        json_close(&j);
    }
    json_int(&j, "materials", s->nmats);
    json_int(&j, "lights", s->nlights);
    json_obj(&j, "bounds");
    json_vec(&j, "min", s->mins);
    json_vec(&j, "max", s->maxs);
    json_close(&j);
    json_num(&j, "area", scene_area(s));
    json_obj(&j, "bsp");
    json_int(&j, "nodes", b->nnodes);
    json_int(&j, "planes", b->nplanes);
    json_int(&j, "depth", b->stats.depth);
    json_int(&j, "splits", b->stats.splits);
    json_int(&j, "fragments", b->nfrags);
    json_num(&j, "fragment_area", bsp_frag_area(b));
    json_close(&j);
    json_obj(&j, "leaves");
    json_int(&j, "total", b->nleaves);
    json_int(&j, "empty", r->portals->empty_leaves);
    json_int(&j, "solid", r->portals->solid_leaves);
    json_close(&j);
    json_obj(&j, "portals");
    json_int(&j, "total", r->portals->n);
    json_int(&j, "open", r->open_portals);
    json_close(&j);
    json_obj(&j, "pvs");
    json_num(&j, "mean_visible_leaves", pvs_density(r->pvs, b));
    json_int(&j, "visible_pairs", r->pvs->visible_pairs);
    json_int(&j, "compressed_bytes", (long long)r->pvs->row_offset[r->pvs->nleaves]);
    json_int(&j, "flow_portals", r->pvs->flow_portals);
    json_int(&j, "capped_portals", r->pvs->capped_portals);
    json_int(&j, "most_flow_steps", r->pvs->most_flow_steps);
    json_int(&j, "flow_steps", r->pvs->flow_steps);
    json_close(&j);
    json_obj(&j, "memory");
    json_int(&j, "bsp", (long long)bsp_memory(b));
    json_int(&j, "portals", (long long)portal_memory(r->portals));
    json_int(&j, "pvs", (long long)pvs_memory(r->pvs));
    json_int(&j, "peak_rss", (long long)rb_peak_rss());
    json_close(&j);
    json_obj(&j, "time");
    json_num(&j, "load", r->t_load);
    json_num(&j, "bsp", r->t_bsp);
    json_num(&j, "portals", r->t_portals);
    json_num(&j, "pvs", r->t_pvs);
    json_close(&j);
    json_str_array(&j, "warnings", s->warnings, s->nwarnings);
    json_int(&j, "warnings_total", s->warnings_total);
    json_end(&j);
}

static void inspect__usage(FILE *f)
{
    fprintf(f, "usage: radbake inspect SCENE [--light X,Y,Z,R,G,B]... [--json] [--threads N]\n"
               "                       [--materials FILE] [--entities] [--allow-leak]   (.map levels)\n");
}

int cmd_inspect(int argc, char **argv)
{
    static const struct option opts[] = {
        {"light", required_argument, NULL, 'l'},
        {"json", no_argument, NULL, 'j'},
        {"threads", required_argument, NULL, 't'},
        {"help", no_argument, NULL, 'h'},
        {"materials", required_argument, NULL, 'm'},
        {"entities", no_argument, NULL, 'e'},
        {"allow-leak", no_argument, NULL, 'a'},
        {NULL, 0, NULL, 0},
    };
    char **lights = calloc(INSPECT_MAX_LIGHTS, sizeof *lights);
    int nlights = 0, json = 0, threads = 0, c, rc = 0;
    cli_scene_opts_t so = {0};
    optind = 1;
    opterr = 0;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case 'l':
            if (nlights >= INSPECT_MAX_LIGHTS) {
                fprintf(stderr, "radbake: too many --light options (at most %d)\n", INSPECT_MAX_LIGHTS);
                free(lights);
                return CLI_EXIT_USAGE;
            }
            {
                scene_light_t l;
                rb_err_t lerr;
                if (scene_parse_light(optarg, &l, &lerr) != 0) {
                    fprintf(stderr, "radbake: %s\n", lerr.msg);
                    free(lights);
                    return CLI_EXIT_USAGE;
                }
            }
            lights[nlights++] = optarg;
            break;
        case 'j':
            json = 1;
            break;
        case 'm':
            so.materials = optarg;
            break;
        case 'e':
            so.entities = 1;
            break;
        case 'a':
            so.allow_leak = 1;
            break;
        case 't':
            if (cli_parse_int("--threads", optarg, 1, 1024, &threads) != 0) {
                free(lights);
                return CLI_EXIT_USAGE;
            }
            break;
        case 'h':
            inspect__usage(stdout);
            free(lights);
            return 0;
        default:
            fprintf(stderr, "radbake inspect: unknown or incomplete option '%s'\n", argv[optind - 1]);
            inspect__usage(stderr);
            free(lights);
            return CLI_EXIT_USAGE;
        }
    }
    if (optind != argc - 1) {
        inspect__usage(stderr);
        free(lights);
        return CLI_EXIT_USAGE;
    }
    const char *path = argv[optind];
    rb_err_t err = {{0}};
    inspect_result_t r = {0};

    double t0 = rb_now();
    so.info = &r.map;
    r.is_map = strlen(path) > 4 && !strcasecmp(path + strlen(path) - 4, ".map");
    r.scene = cli_load_scene_opts(path, lights, nlights, &so, &err);
    free(lights);
    if (!r.scene) {
        fprintf(stderr, "radbake: %s\n", err.msg);
        map_info_free(&r.map);
        return CLI_EXIT_FAIL;
    }
    cli_print_warnings(r.scene);
    double t1 = rb_now();
    r.t_load = t1 - t0;
    /* The bake's first phases, up to the PVS: what inspect reports on.
     * The shorthands below point into k, which owns the scene from here. */
    bake_opts_t bo = {.threads = threads, .pvs_progress = inspect__progress};
    bake_t *k = bake_new(r.scene, &bo);
    int prc = bake_prepare(k, BAKE_PVS, &err);
    cli_progress_done();
    r.bsp = k->bsp;
    r.portals = k->portals;
    r.pvs = k->pvs;
    r.t_bsp = k->t.bsp;
    r.t_portals = k->t.portals;
    r.t_pvs = k->t.pvs;
    if (prc < 0)
        r.pvs = NULL;
    if (prc == 0 && k->pvs_none) {
        /* no PVS worth computing: say so, as the bake does */
        fprintf(stderr, "radbake: %s: %s\n", path, k->scene->nwarnings ? k->scene->warnings[k->scene->nwarnings - 1] : "no PVS");
        if (json) {
            json_t j;
            json_begin(&j, stdout);
            json_str(&j, "scene", path);
            json_int(&j, "leaves", k->bsp->nleaves);
            json_int(&j, "pvs_none", 1);
            json_end(&j);
        } else {
            printf("%s: no PVS (every leaf sees every leaf), %d leaves\n", path, k->bsp->nleaves);
        }
    } else if (!r.pvs) {
        fprintf(stderr, "radbake: %s: %s\n", path, err.msg);
        rc = CLI_EXIT_FAIL;
    } else {
        for (int i = 0; i < r.portals->n; i++)
            r.open_portals += r.portals->p[i].open;
        if (json)
            inspect__json(&r, path);
        else
            inspect__text(&r, path);
    }
    bake_free(k);
    map_info_free(&r.map);
    return rc;
}
