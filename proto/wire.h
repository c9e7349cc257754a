/*
 * wire.h - the wire layer between the coordinator, its workers and the CLI:
 * length-prefixed frames, a streaming frame reader with a size limit,
 * decoding with validation of every field into plain C structs (no
 * protobuf-c type appears here), the sparse per-iteration delta, the
 * connection's message order, and the token file. Sealed sessions (the
 * handshake's keys, sealing and opening frames) are wire_seal.h's; the
 * reduction tree's peer links between workers (sockets, sealed Partial
 * frames) wire_peer.h's.
 *
 * A frame is a 4-byte big-endian payload length, then one protobuf
 * Envelope (proto/radbake.proto: version + one body). docs/protocol.md
 * describes the handshake and the message flow.
 *
 * Usage, receiving (any split of the byte stream, one byte at a time too):
 *
 *     wire_reader_t rd;
 *     wire_reader_init(&rd, max_frame);              // 0: WIRE_DEFAULT_MAX_FRAME
 *     // for each chunk p[0..n) read from the socket:
 *     while (n > 0) {
 *         size_t used;
 *         int rc = wire_reader_feed(&rd, p, n, &used, &err);
 *         p += used, n -= used;
 *         if (rc < 0) -> log err.msg, close the connection
 *         if (rc == 1) {
 *             size_t len;
 *             const uint8_t *f = wire_reader_frame(&rd, &len);
 *             wire_msg_t m;
 *             if (wire_decode(f, len, rd.frames, &dims, &m, &err) < 0) -> log, close
 *             if (wire_order_recv(&order, &m, &err) < 0) -> log, close
 *             dispatch(&m);
 *             wire_msg_clear(&m);
 *         }
 *     }
 *     // at EOF: wire_reader_eof(&rd, &err) < 0 means a truncated frame
 *     wire_reader_free(&rd);
 *
 * Sending:
 *
 *     wire_msg_t m = {.type = WIRE_HEARTBEAT, .heartbeat = {.seq = 7}};
 *     wire_buf_t b = {0};
 *     if (wire_frame_encode(&m, NULL, peer_max_frame, &b, &err) == 0) write(fd, b.data, b.len);
 *     wire_buf_free(&b);
 *
 * Errors: functions return 0 (or a count) on success and a negative RB_E*
 * code on failure with err naming the frame, the message and the field, e.g.
 * "frame 3: IterationResult.receivers[17]=9999 out of range (patches 1200)".
 *
 * Thread safety: no globals except libsodium's one-time initialisation;
 * distinct readers and messages may be used from distinct threads.
 */
#ifndef RB_WIRE_H
#define RB_WIRE_H

#include <stddef.h>
#include <stdint.h>
#include <sys/socket.h>

#include "bake.h"
#include "job.h"
#include "rad.h"
#include "rb.h"
#include "scene.h"
#include "vec.h"

/* ---- limits ------------------------------------------------------------------ */

#define WIRE_VERSION 2 /* 2: Hello/Challenge carry key exchange values; token sessions are sealed */
#define WIRE_DEFAULT_MAX_FRAME (64u << 20) /* payload bytes; --max-frame */
#define WIRE_MIN_FRAME 1024u               /* the smallest limit a peer may set */
#define WIRE_MAX_FRAME_LIMIT (1u << 30)    /* the largest */
#define WIRE_HEADER_BYTES 4
#define WIRE_NONCE_BYTES 32
#define WIRE_MAC_BYTES 32
#define WIRE_KX_BYTES 32        /* an X25519 public key */
#define WIRE_MAX_NAME 64        /* peer, software and file names, bytes */
#define WIRE_MAX_TEXT 1024      /* error and job texts, bytes */
#define WIRE_MAX_LIGHTS 4096    /* point lights of a job (= radbake bake's) */
#define WIRE_MAX_EXTRA_FILES 16 /* MTL files and the like in a Submit */
#define WIRE_MAX_PATCHES (1 << 30)
#define WIRE_MAX_LEAVES (1 << 30)
#define WIRE_MAX_LIST 4096      /* jobs or workers in one list reply */
#define WIRE_MAX_ITERATION 100000000
#define WIRE_MAX_THREADS 4096
#define WIRE_EXP_MIN (-1100)    /* rad_delta_t.exp: 62 - e, e a double's exponent */
#define WIRE_EXP_MAX 1200
#define WIRE_MAX_FILE_SIZE (1ull << 40)
#define WIRE_ACC_LIMIT (INT64_C(1) << 62) /* rad.h: no fixed-point sum reaches it */
#define WIRE_TOKEN_MIN 16       /* token file bytes (after trailing whitespace) */
#define WIRE_TOKEN_MAX 4096
/* The reduction tree (Iterate's tree fields, Partial, wire_peer.h): */
#define WIRE_TREE_KEY_BYTES 32
#define WIRE_MAX_CHILDREN 8        /* children of one reduction-tree node */
#define WIRE_MAX_SHARES 65536      /* share indices 0..WIRE_MAX_SHARES-1 */
#define WIRE_MAX_PEER_ADDR 300     /* "HOST:PORT" text, as wire_parse_hostport takes it */
#define WIRE_MAX_WAIT_MS 3600000
#define WIRE_PARTIAL_MIN_SEALED 17 /* Partial.sealed: the 16-byte tag and at least one byte */
/* The luxel phase (LightWork, LightResult): parts up to BAKE_LIGHT_MAX_PARTS
 * (bake.h), charts up to LMPART_MAX_BYTES (lmpart.h). */
#define WIRE_RADIANCE_BYTES 24     /* LightWork.radiance per patch: R, G, B little-endian doubles */

/* ---- messages ------------------------------------------------------------------ */

typedef enum wire_type {
    WIRE_NONE = 0,
    /* handshake, either side */
    WIRE_HELLO, WIRE_CHALLENGE, WIRE_AUTH, WIRE_WELCOME, WIRE_ERROR, WIRE_HEARTBEAT,
    /* client -> server */
    WIRE_SUBMIT, WIRE_STATUS, WIRE_LIST, WIRE_WORKERS, WIRE_STOP, WIRE_CANCEL, WIRE_RESUME, WIRE_FETCH,
    WIRE_DELETE,
    /* server -> client */
    WIRE_JOB_INFO, WIRE_JOB_LIST, WIRE_WORKER_LIST, WIRE_FETCH_CHUNK,
    /* coordinator <-> worker */
    WIRE_ASSIGN, WIRE_READY, WIRE_ITERATE, WIRE_RESULT, WIRE_RELEASE,
    WIRE_LIGHT_WORK, WIRE_LIGHT_RESULT,
    /* worker <-> worker, on peer links only (wire_peer.h) */
    WIRE_PARTIAL, WIRE_PARTIAL_TAKEN,
    WIRE_NTYPES
} wire_type_t;

typedef enum wire_role { WIRE_ROLE_CLIENT = 1, WIRE_ROLE_WORKER = 2 } wire_role_t;

typedef enum wire_code {
    WIRE_CODE_PROTOCOL = 1, WIRE_CODE_VERSION, WIRE_CODE_AUTH, WIRE_CODE_NOT_FOUND,
    WIRE_CODE_INVALID, WIRE_CODE_BUSY, WIRE_CODE_INTERNAL, WIRE_CODE_CANCELLED
} wire_code_t;

typedef enum wire_job_state {
    WIRE_JOB_QUEUED = 1, WIRE_JOB_PREPARING, WIRE_JOB_RUNNING, WIRE_JOB_STOPPING,
    WIRE_JOB_DONE, WIRE_JOB_STOPPED, WIRE_JOB_CANCELLED, WIRE_JOB_FAILED
} wire_job_state_t;

typedef enum wire_worker_state { WIRE_WORKER_IDLE = 1, WIRE_WORKER_LOADING, WIRE_WORKER_RUNNING } wire_worker_state_t;

typedef enum wire_format { WIRE_FORMAT_OBJ = 1, WIRE_FORMAT_MAP = 2, WIRE_FORMAT_BSP = 3 } wire_format_t;

/* A job's sizes, against which indices are checked. A zero member is
 * unknown: its indices are checked against the WIRE_MAX_* limits only. */
typedef struct wire_dims {
    int npatches, nleaves, nlights;
} wire_dims_t;

typedef struct wire_hello {
    wire_role_t role;
    char name[WIRE_MAX_NAME + 1];     /* goes into the MAC */
    char software[WIRE_MAX_NAME + 1];
    int threads;                      /* workers 1..WIRE_MAX_THREADS, clients 0 */
    uint8_t kx[WIRE_KX_BYTES];        /* the peer's ephemeral X25519 public key */
    int peer_port;                    /* workers: reduction-tree listener 0..65535 (0: none); clients 0 */
} wire_hello_t;

typedef struct wire_challenge {
    uint8_t nonce[WIRE_NONCE_BYTES];
    int token_required;
    uint8_t kx[WIRE_KX_BYTES];        /* token_required: the server's ephemeral X25519 public key */
} wire_challenge_t;

typedef struct wire_auth {
    int has_mac;                      /* 0: no token (loopback only) */
    uint8_t mac[WIRE_MAC_BYTES];      /* the peer's proof (wire_seal.h) */
} wire_auth_t;

typedef struct wire_welcome {
    uint64_t session;
    char software[WIRE_MAX_NAME + 1];
    uint32_t heartbeat_ms;            /* 100..3600000 */
    uint32_t max_frame;               /* WIRE_MIN_FRAME..WIRE_MAX_FRAME_LIMIT */
} wire_welcome_t;

typedef struct wire_error {
    wire_code_t code;
    uint64_t job_id;                  /* or 0 */
    char text[WIRE_MAX_TEXT + 1];
} wire_error_t;

typedef struct wire_heartbeat {
    uint64_t seq;
} wire_heartbeat_t;

/* The bake parameters that decide the result: the solve side (rad_opts_t
 * less threads), the prepare side (job_input_t's sizes,
 * flags, tracer and a compiled level's options) and the outputs (their
 * look; a compiled level's minlight, BSPX lumps and .lit). shooters_per_leaf is
 * rad_opts_t's: RAD_SHOOTERS_AUTO, which travels as 0 (0 here is read as
 * auto too). Convert with wire_params_to_rad_opts / _to_job_input below,
 * never field by field. */
typedef struct wire_params {
    rad_ff_t ff;
    int vis_rays, shooters_per_leaf, max_iterations;
    double threshold;                 /* 0..1 */
    rad_clamp_t clamp;
    int no_pvs;
    uint64_t seed;
    double patch_size, luxel_size;    /* 0: default, else 1e-9..1e12 */
    char materials[WIRE_MAX_NAME + 1]; /* an extra file's name, or "" */
    int entities, allow_leak;         /* 0 or 1 */
    int patch_adapt;                  /* 0, or 1..REFINE_MAX_LEVELS: adaptive patches (job_input_t's) */
    int trace;                        /* 0 default, 1 + trace_backend_t */
    double exposure;                  /* -64..64 */
    int has_camera;                   /* 0, or camera[] holds X,Y,Z,TX,TY,TZ,FOV */
    double camera[7];
    int width, height;                /* 0 0, or both 1..32767 */
    int lighting;                     /* bake_lighting_t: 0 luxel, 1 patch, 2 none */
    int extra;                        /* 0, or 1..LIGHTMAP_MAX_EXTRA */
    int gather;                       /* 0 (the default), or 1..LUXEL_MAX_GATHER */
    int no_gather;                    /* 0 or 1 */
    int lightmap;                     /* bake_lightmap_t: 0 radiance, 1 irradiance */
    /* A compiled level's light step (Submit.format BSP only; all 0
     * otherwise, refused by the coordinator if not). The prepare side
     * travels in the packed job (job_input_t.level), the rest in the
     * params text: */
    job_level_opts_t level;           /* physical, bounce_scale, dirt...: job_level_opts_check's bounds */
    double minlight;                  /* 0 (worldspawn's), or 0..255: the darkest a luxel gets */
    int bspx;                         /* 0 or 1: RGBLIGHTING + LIGHTING_E5BGR9 in the lit level */
    int no_lit;                       /* 0 or 1: no .lit output */
    /* The preparation's budget, within the coordinator's limits; not the
     * result's (in neither the job hash nor the packed job): */
    double prepare_timeout;           /* 0 (the coordinator's), or WIRE_MIN..MAX_PREPARE_TIMEOUT s */
    uint64_t prepare_memory;          /* 0 (the coordinator's), or WIRE_MIN..MAX_PREPARE_MEMORY bytes */
    double vis_adapt;                 /* rad_opts_t.vis_adapt: 0 (off), or WIRE_MIN_VIS_ADAPT..1 */
    int overshoot;                    /* rad_opts_t.overshoot: 0 or 1 */
} wire_params_t;

#define WIRE_MIN_PREPARE_TIMEOUT 0.001
#define WIRE_MAX_PREPARE_TIMEOUT 1e7
#define WIRE_MIN_PREPARE_MEMORY (1ULL << 20)
#define WIRE_MAX_PREPARE_MEMORY (1ULL << 50)
#define WIRE_MIN_VIS_ADAPT 1e-9

/* 1 if p sets any compiled-level option (level, minlight, bspx, no_lit). */
int wire_params_level_any(const wire_params_t *p);

typedef struct wire_file {
    char name[WIRE_MAX_NAME + 1];
    uint8_t *data;
    size_t len;
} wire_file_t;

typedef struct wire_submit {
    char scene_name[WIRE_MAX_NAME + 1];
    wire_format_t format;
    uint8_t *scene;
    size_t scene_len;                 /* >= 1 */
    wire_file_t *extra;
    int nextra;                       /* 0..WIRE_MAX_EXTRA_FILES */
    wire_params_t params;
    scene_light_t *lights;
    int nlights;                      /* 0..WIRE_MAX_LIGHTS */
} wire_submit_t;

typedef struct wire_fetch {
    uint64_t job_id;
    char file[WIRE_MAX_NAME + 1];     /* "" = every output */
} wire_fetch_t;

typedef struct wire_job_info {
    uint64_t job_id;
    wire_job_state_t state;
    char scene_name[WIRE_MAX_NAME + 1];
    int iteration;
    double residual;
    int patches, workers;
    uint64_t rays;
    int64_t submitted_unix;
    char text[WIRE_MAX_TEXT + 1];
    double threshold;                 /* 0..1 */
} wire_job_info_t;

typedef struct wire_job_list {
    wire_job_info_t *jobs;
    int n;                            /* 0..WIRE_MAX_LIST */
} wire_job_list_t;

typedef struct wire_worker_info {
    char name[WIRE_MAX_NAME + 1];
    wire_worker_state_t state;
    uint64_t job_id;
    int threads;
    uint64_t session;
} wire_worker_info_t;

typedef struct wire_worker_list {
    wire_worker_info_t *workers;
    int n;                            /* 0..WIRE_MAX_LIST */
} wire_worker_list_t;

typedef struct wire_fetch_chunk {
    uint64_t job_id;
    char file[WIRE_MAX_NAME + 1];
    uint64_t offset, total_size;
    uint8_t *data;
    size_t len;
    int eof, done;
} wire_fetch_chunk_t;

/* A worker's part of a job: it shoots from the patches of leaves[] and
 * from lights[] (both strictly increasing). */
typedef struct wire_assign {
    uint64_t job_id;
    wire_dims_t dims;                 /* the job's; every member >= 1 but nlights >= 0 */
    int *leaves;
    int nleaves;
    int *lights;
    int nlights;
    wire_params_t params;
    uint8_t *geometry;                /* the packed job (job_input_pack), >= 1 byte */
    size_t geometry_len;
    uint8_t *pvs;                     /* job_pack_pvs's bytes, empty with params.no_pvs */
    size_t pvs_len;
} wire_assign_t;

typedef struct wire_iterate {
    uint64_t job_id;
    int iteration, exp;
    int *shooters;                    /* patches, strictly increasing */
    int nshooters;
    int *light_shooters;              /* lights, strictly increasing */
    int nlight_shooters;
    int *changed;                     /* patches, strictly increasing */
    int nchanged;
    vec3_t *unshot;                   /* nchanged: finite; >= 0 unless has_ambient */
    /* An overshooting job's iteration: its ambient (rad_ambient), finite
     * and >= 0; has_ambient 0 (and ambient zero) for any other job. */
    int has_ambient;
    vec3_t ambient;
    /* The share and its reduction tree. Without a tree every field after
     * `tree` is 0 / "" / NULL and the key all zero; "tree with parent"
     * fields are 0 at the root. */
    int share;                            /* this share's index in the iteration, 0..WIRE_MAX_SHARES-1 */
    int tree;                             /* 1: the share is a node of the iteration's reduction tree */
    char parent[WIRE_MAX_PEER_ADDR + 1];  /* tree: "" = root (its sum goes to the coordinator), else HOST:PORT of the parent's listener */
    int parent_share;                     /* tree with parent: the parent's share index (!= share) */
    int *children;                        /* tree: shares whose sums come to this node: strictly increasing, each != share */
    int nchildren;                        /* 0..WIRE_MAX_CHILDREN */
    uint8_t tree_key[WIRE_TREE_KEY_BYTES];/* tree: the iteration's key for Partial frames (never all zero) */
    int wait_ms;                          /* tree: from receiving the Iterate, how long to wait for the children's sums: 0..WIRE_MAX_WAIT_MS */
    int parent_wait_ms;                   /* tree with parent: from receiving, how long to wait for the parent's PartialTaken: 0..WIRE_MAX_WAIT_MS */
} wire_iterate_t;

/* IterationResult.coding: how g and b travel (docs/protocol.md "Size of the delta").
 * Both are decoded; the encoder writes WIRE_CODING_RATIO. The values
 * decoded are the same either way: only the bytes differ. */
#define WIRE_CODING_NEIGHBOUR 0 /* each minus the previous receiver's, as r */
#define WIRE_CODING_RATIO 1     /* each minus its prediction from r and the previous receiver's ratio */

/* The sparse rad_delta_t of one worker. */
typedef struct wire_result {
    uint64_t job_id;
    int iteration, exp;
    int *shooters;                    /* patches, strictly increasing */
    int nshooters;
    int *light_shooters;              /* lights, strictly increasing */
    int nlight_shooters;
    uint64_t rays;
    int *receivers;                   /* strictly increasing */
    int nreceivers;
    int64_t *acc;                     /* 3 per receiver, each 0..WIRE_ACC_LIMIT-1, not all 0 */
    int *shares;                      /* a tree node's sum: the shares in it, strictly increasing, < WIRE_MAX_SHARES */
    int nshares;                      /* 0..WIRE_MAX_SHARES */
    uint64_t peer_bytes;              /* peer-link bytes of the sum's subtree; any value */
} wire_result_t;

/* The luxel phase in parts (docs/protocol.md "The luxel phase"): light
 * parts[0..nsent) of the job's bake_light_plan, which splits it into
 * nparts, from the solution in radiance (per patch R, G, B as
 * little-endian doubles), or from the one an earlier LightWork of the job
 * carried when radiance_len is 0. */
typedef struct wire_light_work {
    uint64_t job_id;
    uint32_t nparts;        /* 1..BAKE_LIGHT_MAX_PARTS */
    uint32_t *parts;        /* decoded: malloc'd (wire_msg_clear frees); sending: borrowed */
    int nsent;              /* entries of parts: 1..nparts, strictly increasing, each < nparts */
    uint8_t *radiance;      /* as parts */
    size_t radiance_len;    /* 0, or 24 x the job's npatches (a multiple of 24 without dims); each double finite */
} wire_light_work_t;

/* One part lit: its charts, lmpart_take's bytes (lmpart_put checks them). */
typedef struct wire_light_result {
    uint64_t job_id;
    uint32_t part;          /* the part's number in the plan: < BAKE_LIGHT_MAX_PARTS */
    uint8_t *charts;        /* as wire_light_work_t.parts */
    size_t charts_len;      /* 1..LMPART_MAX_BYTES */
    double seconds;         /* the worker's time for the whole LightWork: finite, >= 0 */
} wire_light_result_t;

/* A child's sum, sealed for its parent (wire_partial_seal / _open in
 * wire_peer.h give the construction). */
typedef struct wire_partial {
    uint64_t job_id;        /* non-zero */
    int iteration;          /* 0..WIRE_MAX_ITERATION */
    int share, parent_share;/* 0..WIRE_MAX_SHARES-1, different */
    uint8_t *sealed;        /* malloc'd */
    size_t nsealed;         /* WIRE_PARTIAL_MIN_SEALED .. WIRE_MAX_FRAME_LIMIT */
} wire_partial_t;

/* The parent's receipt for the Partial of `share`. */
typedef struct wire_partial_taken {
    uint64_t job_id;        /* non-zero */
    int iteration;          /* 0..WIRE_MAX_ITERATION */
    int share;              /* 0..WIRE_MAX_SHARES-1 */
} wire_partial_taken_t;

/* One message. Which member is set follows type; job_id serves
 * WIRE_STATUS, WIRE_STOP, WIRE_CANCEL, WIRE_RESUME, WIRE_READY and
 * WIRE_RELEASE; WIRE_LIST and WIRE_WORKERS have no member. */
typedef struct wire_msg {
    wire_type_t type;
    union {
        wire_hello_t hello;
        wire_challenge_t challenge;
        wire_auth_t auth;
        wire_welcome_t welcome;
        wire_error_t error;
        wire_heartbeat_t heartbeat;
        wire_submit_t submit;
        struct {                      /* the JobRef bodies */
            uint64_t job_id;
            double ref_threshold;     /* Resume: 0 or 1e-12..1 */
            int ref_max_iterations;   /* Resume: 0..WIRE_MAX_ITERATION */
        };
        wire_fetch_t fetch;
        wire_job_info_t job_info;
        wire_job_list_t job_list;
        wire_worker_list_t worker_list;
        wire_fetch_chunk_t fetch_chunk;
        wire_assign_t assign;
        wire_iterate_t iterate;
        wire_result_t result;
        wire_partial_t partial;
        wire_partial_taken_t partial_taken;
        wire_light_work_t light_work;
        wire_light_result_t light_result;
    };
} wire_msg_t;

/* "Hello", "IterationResult", ... (the proto's message names; "Status" and
 * the like for the JobRef bodies). Never NULL. */
const char *wire_type_name(wire_type_t t);

/* Free the arrays of a message that wire_decode or wire_result_from_delta
 * filled (or that the caller filled with malloc'd arrays) and set its type
 * to WIRE_NONE. Accepts NULL and WIRE_NONE. */
void wire_msg_clear(wire_msg_t *m);

/* Check every field of m against the bounds of radbake.proto and dims (may
 * be NULL). Returns 0, or RB_EINVAL / RB_ELIMIT with err naming the field
 * ("Iterate.changed[3]=7 not above changed[2]=7"). wire_decode and the
 * encoders call it, so what is sent is what a peer accepts. */
int wire_check(const wire_msg_t *m, const wire_dims_t *dims, rb_err_t *err);

/* ---- frames -------------------------------------------------------------------- */

/* A growable byte buffer; {0} is empty. */
typedef struct wire_buf {
    uint8_t *data;
    size_t len, cap;
} wire_buf_t;

void wire_buf_free(wire_buf_t *b);

/* Check m (wire_check with dims) and append its frame (length + Envelope)
 * to out. Returns 0, the wire_check error, or RB_ELIMIT if the payload
 * would exceed max_frame (0: WIRE_DEFAULT_MAX_FRAME); out is unchanged on
 * failure. */
int wire_frame_encode(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, wire_buf_t *out,
                      rb_err_t *err);

/* The same into buf[0..cap): *len is the frame's size. RB_ELIMIT if it
 * does not fit (*len is then the size it needs). */
int wire_frame_encode_to(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, uint8_t *buf,
                         size_t cap, size_t *len, rb_err_t *err);

/* The size wire_frame_encode would append for m, without packing it:
 * 0 and *len, or its errors. */
int wire_frame_size(const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, size_t *len, rb_err_t *err);

/* An Error frame in an Envelope of an older version (1..127): the one
 * answer a peer of that version can still read ("protocol version 1,
 * this server speaks version 2"). */
int wire_frame_encode_error(uint32_t version, const wire_msg_t *m, wire_buf_t *out, rb_err_t *err);

/* The Envelope.version of a payload that parses as an Envelope, else 0:
 * which version to answer a refused peer in. */
uint32_t wire_frame_version(const uint8_t *payload, size_t len);

/* Decode one frame's payload (after the length) into out, which the
 * caller clears with wire_msg_clear. Checks: the Envelope parses, no field
 * of it appears twice (so a second body is caught, which protobuf would
 * merge silently), version is WIRE_VERSION, a body is set, no unknown
 * field anywhere, decoding allocates at most 16 x len + 64 KiB, and
 * wire_check(out, dims). frame_no (1-based, rd.frames) prefixes messages.
 * Returns 0, or RB_EPARSE / RB_EINVAL / RB_ELIMIT with out set to
 * WIRE_NONE (nothing to clear). */
int wire_decode(const uint8_t *payload, size_t len, uint64_t frame_no, const wire_dims_t *dims, wire_msg_t *out,
                rb_err_t *err);

/* ---- the streaming reader ------------------------------------------------------ */

typedef struct wire_reader {
    uint32_t max_frame;     /* payload limit */
    uint64_t frames;        /* complete frames so far: the number of the one just yielded */
    uint64_t offset;        /* bytes consumed so far */
    /* private */
    uint8_t head[WIRE_HEADER_BYTES];
    int nhead, ready, failed;
    uint32_t need;          /* the current frame's payload length */
    uint8_t *buf;
    size_t len, cap;
} wire_reader_t;

/* max_frame 0: WIRE_DEFAULT_MAX_FRAME; clamped to
 * [WIRE_MIN_FRAME, WIRE_MAX_FRAME_LIMIT]. Allocates nothing. */
void wire_reader_init(wire_reader_t *r, uint32_t max_frame);
void wire_reader_free(wire_reader_t *r);

/* Consume bytes from data[0..n) up to the end of the next frame; *used is
 * how many. Returns 1 when a frame is complete (wire_reader_frame gives
 * it, valid until the next feed), 0 when all n bytes were taken and more
 * are needed, or RB_ELIMIT when a frame announces more than max_frame
 * (checked on its header, before any of its payload is buffered). The
 * buffer grows with the bytes that arrive (never past the announced
 * length), so a peer that announces a large frame and stalls costs what it
 * sent. After a failure every call returns RB_EPARSE. */
int wire_reader_feed(wire_reader_t *r, const void *data, size_t n, size_t *used, rb_err_t *err);

/* The frame the last feed completed (NULL if none); its payload length in
 * *len. */
const uint8_t *wire_reader_frame(const wire_reader_t *r, size_t *len);

/* The stream ended: 0 at a frame boundary, RB_EPARSE ("truncated frame 4:
 * 100 of 2000 payload bytes") inside a frame. */
int wire_reader_eof(const wire_reader_t *r, rb_err_t *err);

/* Bytes the reader holds allocated (never more than max_frame). */
size_t wire_reader_buffered(const wire_reader_t *r);

/* ---- parameters <-> the library's options (wire_params.c) ----------------------- */

/* The one conversion between a job's wire_params_t and the solver's and
 * the job's options; the coordinator, the workers and the CLI all use it.
 *
 *     rad_opts_t ro;
 *     wire_params_to_rad_opts(&p, &ro);           // then ro.threads = ...
 *     job_input_t in = {.scene = ..., ...};
 *     wire_params_to_job_input(&p, &in);          // in.materials points into p
 *
 * The auto-shooters mapping is pinned here: BakeParams.shooters_per_leaf 0
 * on the wire is RAD_SHOOTERS_AUTO in wire_params_t and rad_opts_t. The
 * tracer travels as 0 (the receiver's default) or 1 + trace_backend_t. */

/* shooters_per_leaf: 0 or RAD_SHOOTERS_AUTO -> RAD_SHOOTERS_AUTO, else v. */
int wire_shooters_to_rad(int v);

/* shooters_per_leaf on the wire: RAD_SHOOTERS_AUTO (or 0) -> 0, else v. */
uint32_t wire_shooters_to_wire(int v);

/* wire_params_t.trace (0, or 1 + trace_backend_t) as a backend: 0 is
 * trace_default_backend() of this build. */
trace_backend_t wire_trace_backend(int trace);

/* A backend as wire_params_t.trace: 1 + b (never 0). */
int wire_trace_code(trace_backend_t b);

/* *o = rad_opts_default() with every solve field p carries: ff, vis_rays,
 * shooters_per_leaf (wire_shooters_to_rad), max_iterations, threshold,
 * clamp, no_pvs, seed, vis_adapt, overshoot. threads (0) does not travel. */
void wire_params_to_rad_opts(const wire_params_t *p, rad_opts_t *o);

/* The inverse: those fields of *p from o (shooters as RAD_SHOOTERS_AUTO
 * for auto); the other fields of *p are left alone. */
void wire_params_from_rad_opts(wire_params_t *p, const rad_opts_t *o);

/* The prepare-side fields of p into *in: patch_size, luxel_size, no_pvs,
 * materials (NULL for "", else pointing into p: keep p alive), entities,
 * allow_leak, trace (wire_trace_backend) and level. Nothing else of *in
 * changes. */
void wire_params_to_job_input(const wire_params_t *p, job_input_t *in);

/* The inverse: those fields of *p from in, trace as wire_trace_code. 0, or
 * RB_ELIMIT (p unchanged) if in->materials is longer than WIRE_MAX_NAME. */
int wire_params_from_job_input(wire_params_t *p, const job_input_t *in, rb_err_t *err);

/* 0 if every prepare-side field of p equals in's (p's trace 0 matching
 * this build's default backend), else RB_EINVAL with err naming the first
 * that differs: "params.patch_size=0.5 but the job says 0.25". */
int wire_params_match_job_input(const wire_params_t *p, const job_input_t *in, rb_err_t *err);

/* The output options p carries (exposure, lighting, lightmap, extra,
 * gather (no_gather as -1), preview size and camera, minlight, bspx,
 * no_lit); every other field of the result is 0 / NULL. The coordinator's
 * outputs and a worker's part of the luxel phase both start from it, so
 * they light alike; the caller adds threads, rad and the rest. */
bake_out_opts_t wire_params_to_out_opts(const wire_params_t *p);

/* ---- the message order of a connection ----------------------------------------- */

typedef enum wire_side { WIRE_SIDE_SERVER = 0, WIRE_SIDE_PEER = 1 } wire_side_t;

/* Which message may come next on one connection to the coordinator, seen
 * from one side: the server expects Hello, then Auth, then its role's
 * requests; a peer expects Challenge, then Welcome, then its role's
 * messages. Error is accepted at any point, Heartbeat once the handshake
 * is done; Partial and PartialTaken never (they travel on peer links,
 * which have no handshake and do not use wire_order). */
typedef struct wire_order {
    wire_side_t side;
    wire_role_t role;   /* the peer's role (from Hello on the server side) */
    int phase;          /* private */
} wire_order_t;

/* role: on the peer side, the peer's own role; ignored by the server. */
void wire_order_init(wire_order_t *o, wire_side_t side, wire_role_t role);

/* m was received: 0 if it may come now (and the order advances), else
 * RB_EINVAL ("Submit before the handshake is done"). */
int wire_order_recv(wire_order_t *o, const wire_msg_t *m, rb_err_t *err);

/* 1 once the handshake is done on this connection. */
int wire_order_open(const wire_order_t *o);

/* ---- the per-iteration delta ------------------------------------------------------ */

/* Fill out (type WIRE_RESULT) from d: its shooters sorted and split into
 * patches and lights, its rays, and the receivers with any non-zero
 * channel. out's arrays are malloc'd (wire_msg_clear). Returns 0, or
 * RB_EINVAL (out WIRE_NONE) if d names a shooter twice or holds a value
 * outside -(WIRE_ACC_LIMIT-1)..WIRE_ACC_LIMIT-1. */
int wire_result_from_delta(const rad_delta_t *d, uint64_t job_id, wire_msg_t *out, rb_err_t *err);

/* d += r, exactly (integer adds; results of disjoint shooter sets may be
 * merged in any order with the same bits): acc, shooters (lights as
 * RAD_LIGHT_ID), rays. Returns 0, or RB_EINVAL (d unchanged) if r belongs
 * to another iteration or exponent, or names a patch >= d->npatches, or a
 * sum would reach +-WIRE_ACC_LIMIT, or (signed_ok 0: a job that does not
 * overshoot) a value is negative. */
int wire_result_merge(const wire_result_t *r, rad_delta_t *d, int signed_ok, rb_err_t *err);

/* ---- the luxel phase's radiance ------------------------------------------------- */

/* The solution as LightWork.radiance: WIRE_RADIANCE_BYTES x npatches bytes
 * (malloc'd, *len their count) of radiance[i].x, .y, .z as little-endian
 * doubles. Never fails (out of memory aborts). */
uint8_t *wire_radiance_pack(const vec3_t *radiance, int npatches, size_t *len);

/* The inverse into out[0..npatches): 0, or RB_EINVAL / RB_ELIMIT with err
 * naming the field when bytes is not exactly npatches' worth of finite
 * doubles (out is then untouched). */
int wire_radiance_unpack(const uint8_t *bytes, size_t len, int npatches, vec3_t *out, rb_err_t *err);

/* ---- authentication ----------------------------------------------------------------- */

typedef struct wire_token {
    uint8_t key[WIRE_TOKEN_MAX];
    size_t len;
} wire_token_t;

/* The token file to use: opt if given, else $RADBAKE_TOKEN_FILE, else NULL
 * (no token: loopback peers only). */
const char *wire_token_path(const char *opt);

/* Read the token (the file's bytes less trailing whitespace). Returns 0,
 * or RB_EIO (missing, unreadable), RB_EEMPTY (empty), RB_ELIMIT (shorter
 * than WIRE_TOKEN_MIN or longer than WIRE_TOKEN_MAX), with err naming the
 * file. If the file is readable or writable by group or others, warn (may
 * be NULL) gets a message, else warn->msg is "". */
int wire_token_load(const char *path, wire_token_t *tok, rb_err_t *warn, rb_err_t *err);

/* Zero the key (sodium_memzero). */
void wire_token_wipe(wire_token_t *tok);

/* WIRE_NONCE_BYTES random bytes (randombytes_buf). 0, or RB_EIO if
 * libsodium cannot initialise. */
int wire_nonce(uint8_t nonce[WIRE_NONCE_BYTES]);

/* 1 if sa is a loopback address (127.0.0.0/8, ::1, ::ffff:127.0.0.0/104),
 * the only peers a server without a token accepts. */
int wire_peer_is_loopback(const struct sockaddr *sa);

#endif
