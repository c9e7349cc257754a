/*
 * schedule.c - leaf partition and per-iteration share bookkeeping (schedule.h).
 * Workload: a partition is O(leaves); the costs are O(leaves^2 / 8) once
 * per job (one PVS row per leaf); a split is O(shooters log shooters).
 */
#include "schedule.h"

#include <assert.h>
#include <stdlib.h>
#include <string.h>

double *sched_leaf_costs(const bake_t *j, double **seen_out)
{
    int nl = j->bsp->nleaves;
    const int *lf = j->patches->leaf_first;
    double *cost = rb_calloc((size_t)RB_MAX(nl, 1), sizeof *cost);
    double *seen = rb_calloc((size_t)RB_MAX(nl, 1), sizeof *seen);
    uint8_t *row = j->pvs ? rb_malloc((size_t)RB_MAX(j->pvs->row_bytes, 1)) : NULL;
    for (int l = 0; l < nl; l++) {
        int own = lf[l + 1] - lf[l];
        if (!j->pvs) {
            seen[l] = (double)j->patches->n;
        } else {
            pvs_row(j->pvs, l, row);
            for (int m = 0; m < nl; m++)
                if (row[m >> 3] & (1u << (m & 7)))
                    seen[l] += lf[m + 1] - lf[m];
        }
        cost[l] = (double)own * seen[l];
    }
    free(row);
    if (seen_out)
        *seen_out = seen;
    else
        free(seen);
    return cost;
}

int *sched_light_leaves(const bake_t *j)
{
    int n = j->scene->nlights;
    if (n == 0)
        return NULL;
    int *ll = rb_malloc((size_t)n * sizeof *ll);
    for (int i = 0; i < n; i++)
        ll[i] = bsp_point_leaf(j->bsp, j->scene->lights[i].pos);
    return ll;
}

void sched_partition(const double *cost, int nleaves, const int *threads, int nw, int *owner)
{
    assert(nw >= 1);
    double total = 0, tw = 0;
    for (int l = 0; l < nleaves; l++)
        total += cost[l];
    for (int k = 0; k < nw; k++)
        tw += threads[k] >= 1 ? threads[k] : 1;
    /* Leaf l goes to the worker whose slice of [0, total) holds the
     * middle of l's cost interval: contiguous and monotone by design. */
    double before = 0, bound = 0;
    int k = 0;
    bound = total * (threads[0] >= 1 ? threads[0] : 1) / tw;
    for (int l = 0; l < nleaves; l++) {
        double mid = before + cost[l] / 2;
        while (k < nw - 1 && mid >= bound) {
            k++;
            bound += total * (threads[k] >= 1 ? threads[k] : 1) / tw;
        }
        owner[l] = total > 0 ? k : (int)((long long)l * nw / (nleaves > 0 ? nleaves : 1));
        before += cost[l];
    }
}

static int cmp_int(const void *a, const void *b)
{
    int x = *(const int *)a, y = *(const int *)b;
    return (x > y) - (x < y);
}

typedef struct sched__item {
    double cost;
    int i;
} sched__item_t;

static int sched__by_cost(const void *a, const void *b)
{
    const sched__item_t *x = a, *y = b;
    if (x->cost != y->cost)
        return x->cost > y->cost ? -1 : 1;
    return (x->i > y->i) - (x->i < y->i);
}

int sched_split(sched_iter_t *it, const bake_t *j, const int *light_leaf, const int *owner, const double *seen,
                const int *threads, const uint64_t *sessions, int nw, const int *ids, int n)
{
    int first = it->n;
    int *who = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *who);
    sched__item_t *items = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *items);
    double *load = rb_calloc((size_t)nw, sizeof *load);
    for (int i = 0; i < n; i++) {
        int leaf = ids[i] >= 0 ? j->patches->p[ids[i]].leaf : light_leaf[RAD_ID_LIGHT(ids[i])];
        items[i].cost = leaf >= 0 ? seen[leaf] + 1 : (double)j->patches->n;
        items[i].i = i;
        who[i] = leaf >= 0 ? owner[leaf] : 0;
        assert(who[i] >= 0 && who[i] < nw);
    }
    /* Largest first, each to the worker that would finish it soonest
     * (load over threads); its home wins ties. A pure function of the
     * shooters and the ready workers, so a redo splits the same way. */
    qsort(items, (size_t)n, sizeof *items, sched__by_cost);
    for (int q = 0; q < n; q++) {
        int i = items[q].i, best = who[i];
        double c = items[q].cost;
        double tb = (load[best] + c) / RB_MAX(threads[best], 1);
        for (int k = 0; k < nw; k++) {
            double tk = (load[k] + c) / RB_MAX(threads[k], 1);
            if (tk < tb * (1 - 1e-12)) {
                tb = tk;
                best = k;
            }
        }
        who[i] = best;
        load[best] += c;
    }
    free(items);
    free(load);
    for (int k = 0; k < nw; k++) {
        int np = 0, nl = 0;
        for (int i = 0; i < n; i++)
            if (who[i] == k)
                (ids[i] >= 0 ? np++ : nl++);
        if (np + nl == 0)
            continue;
        if (it->n == it->cap)
            rb_grow(&it->s, &it->cap, it->n + 1, sizeof *it->s);
        sched_share_t *s = &it->s[it->n++];
        memset(s, 0, sizeof *s);
        s->worker = sessions[k];
        s->patches = rb_malloc((size_t)RB_MAX(np, 1) * sizeof(int));
        s->lights = rb_malloc((size_t)RB_MAX(nl, 1) * sizeof(int));
        for (int i = 0; i < n; i++)
            if (who[i] == k) {
                if (ids[i] >= 0)
                    s->patches[s->npatches++] = ids[i];
                else
                    s->lights[s->nlights++] = RAD_ID_LIGHT(ids[i]);
            }
        qsort(s->patches, (size_t)s->npatches, sizeof(int), cmp_int);
        qsort(s->lights, (size_t)s->nlights, sizeof(int), cmp_int);
        s->state = SHARE_OUT;
        s->took_s = -1;
        it->out++;
    }
    free(who);
    return first;
}

int *sched_share_ids(const sched_iter_t *it, int k, int *n)
{
    const sched_share_t *s = &it->s[k];
    int *ids = rb_malloc((size_t)RB_MAX(s->npatches + s->nlights, 1) * sizeof *ids);
    memcpy(ids, s->patches, (size_t)s->npatches * sizeof *ids);
    for (int i = 0; i < s->nlights; i++)
        ids[s->npatches + i] = RAD_LIGHT_ID(s->lights[i]);
    *n = s->npatches + s->nlights;
    return ids;
}

void sched_void(sched_iter_t *it, int k)
{
    assert(it->s[k].state == SHARE_OUT);
    it->s[k].state = SHARE_VOID;
    it->out--;
    it->redone++;
}

int sched_matches(const sched_iter_t *it, int k, const int *patches, int npatches, const int *lights, int nlights)
{
    const sched_share_t *s = &it->s[k];
    return s->npatches == npatches && s->nlights == nlights &&
           (npatches == 0 || memcmp(s->patches, patches, (size_t)npatches * sizeof(int)) == 0) &&
           (nlights == 0 || memcmp(s->lights, lights, (size_t)nlights * sizeof(int)) == 0);
}

void sched_tree(sched_iter_t *it, const int *nodes, int n)
{
    for (int i = 0; i < n; i++) {
        sched_share_t *s = &it->s[nodes[i]];
        s->tree = 1;
        s->parent = i > 0 ? nodes[(i - 1) / 2] : -1;
        s->nchildren = 0;
        for (int c = 2 * i + 1; c <= 2 * i + 2 && c < n; c++)
            s->children[s->nchildren++] = nodes[c];
    }
    /* heights bottom up: a child's index is above its parent's */
    for (int i = n - 1; i >= 0; i--) {
        sched_share_t *s = &it->s[nodes[i]];
        s->height = 0;
        for (int c = 0; c < s->nchildren; c++)
            s->height = RB_MAX(s->height, it->s[s->children[c]].height + 1);
    }
}

int *sched_tree_ids(const sched_iter_t *it, const int *shares, int n, int *nids, int **patches, int *np, int **lights,
                     int *nl)
{
    int tp = 0, tl = 0;
    for (int i = 0; i < n; i++) {
        if (shares[i] >= it->n || !it->s[shares[i]].tree)
            return NULL;
        tp += it->s[shares[i]].npatches;
        tl += it->s[shares[i]].nlights;
    }
    *patches = rb_malloc((size_t)RB_MAX(tp, 1) * sizeof **patches);
    *lights = rb_malloc((size_t)RB_MAX(tl, 1) * sizeof **lights);
    *np = *nl = 0;
    for (int i = 0; i < n; i++) {
        const sched_share_t *s = &it->s[shares[i]];
        memcpy(*patches + *np, s->patches, (size_t)s->npatches * sizeof **patches);
        memcpy(*lights + *nl, s->lights, (size_t)s->nlights * sizeof **lights);
        *np += s->npatches;
        *nl += s->nlights;
    }
    qsort(*patches, (size_t)*np, sizeof **patches, cmp_int);
    qsort(*lights, (size_t)*nl, sizeof **lights, cmp_int);
    int *ids = rb_malloc((size_t)RB_MAX(tp + tl, 1) * sizeof *ids);
    for (int i = 0; i < *nl; i++)
        ids[i] = RAD_LIGHT_ID((*lights)[i]);
    memcpy(ids + *nl, *patches, (size_t)*np * sizeof *ids);
    *nids = tp + tl;
    return ids;
}

void sched_iter_clear(sched_iter_t *it)
{
    for (int k = 0; k < it->n; k++) {
        free(it->s[k].patches);
        free(it->s[k].lights);
    }
    free(it->s);
    memset(it, 0, sizeof *it);
}
