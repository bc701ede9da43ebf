/* The angular views of a light field and their order.
 *
 * A view is one angle (u, v), u the row angle growing downwards, v the column angle, both in
 * -c..c with c = nnum/2. Its page index in a stack of all nnum^2 views is (u + c) * nnum + (v + c).
 *
 * The selected views (u^2 + v^2 <= r^2) are ordered along a square spiral from (0,0) whose first step is
 * (0,+1), turning clockwise (right, down, left, up, with step lengths 1,1,2,2,3,3,...). This order is a
 * contract: it is the channel order of SeReNet's input. For nnum 13, r 4 it gives the 49 views
 * 84 85 98 97 96 83 70 ... 88 136 80 32.
 */
#ifndef SLFM_RECON_VIEWS_H
#define SLFM_RECON_VIEWS_H

typedef struct {
    int u, v;   /* angle coordinates, -c..c */
    int index;  /* (u + c) * nnum + (v + c) */
} slfm_view;

/* Writes the selected views in spiral order into out[0..max) and returns how many there are (which
 * may exceed max: call with max = 0 to count). Returns -1 for nnum < 1 or even, or radius < 0. */
int slfm_views_select(int nnum, double radius, slfm_view *out, int max);

/* Index of a view in a full nnum^2 stack. */
static inline int slfm_view_index(int nnum, int u, int v) { return (u + nnum / 2) * nnum + (v + nnum / 2); }

#endif
