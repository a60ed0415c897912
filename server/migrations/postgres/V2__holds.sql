-- Version 2: credits held for requests in flight ("reserve before work").
--
-- A request whose work costs someone's time (a person on the annotation page, an expert worker
-- process) holds the least it can cost before that work is asked for. The hold is carried by the
-- key's claim (key_claims.held, with the run it is for), so it lives exactly as long as the claim:
-- released with it, taken over with it when stale, and consumed by the key's own charge, which
-- deletes the claim in its transaction. Every charge and every hold counts the live holds of the
-- account and the run against their budgets (stagger_held), so concurrent requests cannot all
-- pass a budget that pays for one of them.

ALTER TABLE key_claims
    ADD COLUMN run_id text,
    ADD COLUMN held bigint NOT NULL DEFAULT 0 CHECK (held >= 0);
CREATE INDEX key_claims_held_by_run ON key_claims(run_id) WHERE held > 0;

-- Credits held by live claims on the account p_account (when given) or the run p_run. A claim is
-- live while its holder connection is and for 600 s at most (claims::CLAIM_TTL, the age after
-- which any claim is taken over).
CREATE FUNCTION stagger_held(p_account text, p_run text) RETURNS bigint
LANGUAGE sql STABLE AS $$
    SELECT coalesce(sum(kc.held), 0)::bigint FROM key_claims kc
    WHERE kc.held > 0
      AND (p_account IS NULL OR kc.account_id = p_account)
      AND (p_run IS NULL OR kc.run_id = p_run)
      AND kc.claimed_at >= now() - interval '600 seconds'
      AND EXISTS (SELECT 1 FROM pg_stat_activity s
                  WHERE s.pid = kc.holder_pid AND s.backend_start = kc.holder_start)
$$;

-- Holds p_amount credits for the key (p_account, p_key), which the calling connection must hold
-- claimed, on the run p_run. Locks the account, then the run (the global order of
-- stagger_charge), and checks the amount against what they leave after their charges and every
-- other live hold. Returns one row: outcome 'held' (remaining: what is left to the request, its
-- own hold included; scope 'account' or 'run'), 'no_run', 'closed', 'account_budget' or
-- 'run_budget' (remaining: what is left), or 'lost' (the calling connection no longer holds the
-- claim).
CREATE FUNCTION stagger_hold(p_account text, p_run text, p_key text, p_amount bigint)
RETURNS TABLE (outcome text, remaining bigint, scope text)
LANGUAGE plpgsql AS $$
DECLARE
    account_left bigint;
    run_owner text;
    run_closed boolean;
    run_left bigint;
BEGIN
    -- The locks first, each statement after them with a snapshot taken once they are held, so
    -- that a hold or charge committed while this one waited is counted.
    PERFORM 1 FROM accounts a WHERE a.account_id = p_account FOR NO KEY UPDATE;
    PERFORM 1 FROM runs r WHERE r.run_id = p_run FOR NO KEY UPDATE;
    UPDATE key_claims kc SET held = 0, run_id = NULL
        WHERE kc.account_id = p_account AND kc.idempotency_key = p_key;
    SELECT a.budget - a.spent - stagger_held(p_account, NULL) INTO account_left
        FROM accounts a WHERE a.account_id = p_account;
    SELECT r.account_id, r.closed,
            CASE WHEN r.budget_cap IS NOT NULL
                THEN greatest(r.budget_cap - r.spent - stagger_held(NULL, p_run), 0) END
        INTO run_owner, run_closed, run_left
        FROM runs r WHERE r.run_id = p_run;
    IF account_left IS NULL OR run_owner IS DISTINCT FROM p_account THEN
        RETURN QUERY SELECT 'no_run'::text, NULL::bigint, NULL::text; RETURN;
    END IF;
    IF run_closed THEN
        RETURN QUERY SELECT 'closed'::text, NULL::bigint, NULL::text; RETURN;
    END IF;
    account_left := greatest(account_left, 0);
    IF p_amount > account_left THEN
        RETURN QUERY SELECT 'account_budget'::text, account_left, 'account'::text; RETURN;
    END IF;
    IF run_left IS NOT NULL AND p_amount > run_left THEN
        RETURN QUERY SELECT 'run_budget'::text, run_left, 'run'::text; RETURN;
    END IF;
    UPDATE key_claims kc SET held = p_amount, run_id = p_run
        WHERE kc.account_id = p_account AND kc.idempotency_key = p_key
          AND kc.holder_pid = pg_backend_pid();
    IF NOT FOUND THEN
        RETURN QUERY SELECT 'lost'::text, NULL::bigint, NULL::text; RETURN;
    END IF;
    IF run_left IS NOT NULL AND run_left < account_left THEN
        RETURN QUERY SELECT 'held'::text, run_left, 'run'::text;
    ELSE
        RETURN QUERY SELECT 'held'::text, account_left, 'account'::text;
    END IF;
END;
$$;

-- stagger_charge as in version 1, with the live holds of other keys counted against the budgets.
CREATE OR REPLACE FUNCTION stagger_charge(
    p_run text[], p_account text[], p_kind text[], p_count bigint[], p_price bigint[],
    p_amount bigint[], p_key text[], p_hash text[], p_at bigint[], p_response bytea[])
RETURNS TABLE (i integer, outcome text, entry_id bigint, amount bigint, remaining bigint,
               payload_hash text, response bytea)
LANGUAGE plpgsql AS $$
#variable_conflict use_column
DECLARE
    n integer := coalesce(array_length(p_run, 1), 0);
    k integer;
    v_outcome text[] := array_fill(NULL::text, ARRAY[n]);
    v_remaining bigint[] := array_fill(NULL::bigint, ARRAY[n]);
    v_entry bigint[] := array_fill(NULL::bigint, ARRAY[n]);
    v_hash text[] := array_fill(NULL::text, ARRAY[n]);
    v_response bytea[] := array_fill(NULL::bytea, ARRAY[n]);
    v_amount bigint[] := array_fill(NULL::bigint, ARRAY[n]);
    v_accepted integer[] := ARRAY[]::integer[];
    v_inserted integer[] := ARRAY[]::integer[];
    v_later integer[] := ARRAY[]::integer[];
    prior record;
    cur_account text := NULL;
    account_left bigint;
    cur_run text := NULL;
    run_owner text;
    run_closed boolean;
    run_left bigint;
BEGIN
    IF n = 0 THEN
        RETURN;
    END IF;
    -- Whatever the outcome, a key is no longer in flight once its charge is decided, and its
    -- hold (carried by its claim) becomes the charge: the budgets below count the other holds.
    DELETE FROM key_claims kc USING unnest(p_account, p_key) AS u(a, k)
        WHERE kc.account_id = u.a AND kc.idempotency_key = u.k;
    -- Keys charged before.
    FOR prior IN
        SELECT u.ord AS j, c.payload_hash AS h, c.response AS r, c.amount AS a
        FROM unnest(p_account, p_key) WITH ORDINALITY AS u(a, k, ord)
        JOIN charges c ON c.account_id = u.a AND c.idempotency_key = u.k
    LOOP
        IF prior.h = p_hash[prior.j] THEN
            v_outcome[prior.j] := 'replayed';
            v_hash[prior.j] := prior.h; v_response[prior.j] := prior.r; v_amount[prior.j] := prior.a;
        ELSE
            v_outcome[prior.j] := 'mismatch';
        END IF;
    END LOOP;
    -- A key asked for twice in one group: the later ones are answered after the insert, from the
    -- first one's row.
    FOR prior IN
        SELECT d.ord AS j FROM (
            SELECT u.ord, row_number() OVER (PARTITION BY u.a, u.k ORDER BY u.ord) AS nth
            FROM unnest(p_account, p_key) WITH ORDINALITY AS u(a, k, ord)) d
        WHERE d.nth > 1
    LOOP
        IF v_outcome[prior.j] IS NULL THEN
            v_outcome[prior.j] := 'later';
            v_later := v_later || prior.j::integer;
        END IF;
    END LOOP;
    -- Every account, then every run, of the group, in sorted order.
    PERFORM 1 FROM accounts a WHERE a.account_id = ANY (p_account)
        ORDER BY a.account_id FOR NO KEY UPDATE;
    PERFORM 1 FROM runs r WHERE r.run_id = ANY (p_run) ORDER BY r.run_id FOR NO KEY UPDATE;
    -- The budgets, checked in memory against the locked rows (the group is sorted by account,
    -- then run).
    FOR k IN 1..n LOOP
        CONTINUE WHEN v_outcome[k] IS NOT NULL;
        IF cur_account IS DISTINCT FROM p_account[k] THEN
            cur_account := p_account[k];
            SELECT a.budget - a.spent - stagger_held(cur_account, NULL) INTO account_left
                FROM accounts a WHERE a.account_id = cur_account;
            cur_run := NULL;
        END IF;
        IF cur_run IS DISTINCT FROM p_run[k] THEN
            cur_run := p_run[k];
            -- run_left stays NULL for a run without a cap (greatest() would skip the NULL).
            run_owner := NULL;
            SELECT r.account_id, r.closed,
                    CASE WHEN r.budget_cap IS NOT NULL
                        THEN greatest(r.budget_cap - r.spent - stagger_held(NULL, cur_run), 0) END
                INTO run_owner, run_closed, run_left
                FROM runs r WHERE r.run_id = cur_run;
        END IF;
        IF run_owner IS DISTINCT FROM p_account[k] OR account_left IS NULL THEN
            v_outcome[k] := 'no_run';
        ELSIF run_closed THEN
            v_outcome[k] := 'closed';
        ELSIF p_amount[k] < 0 OR p_amount[k] > account_left THEN
            v_outcome[k] := 'account_budget'; v_remaining[k] := account_left;
        ELSIF run_left IS NOT NULL AND p_amount[k] > run_left THEN
            v_outcome[k] := 'run_budget'; v_remaining[k] := run_left;
        ELSE
            v_accepted := v_accepted || k;
            account_left := account_left - p_amount[k];
            run_left := run_left - p_amount[k];
        END IF;
    END LOOP;
    -- One insert for the accepted charges. A key another transaction committed meanwhile inserts
    -- nothing (the insert waits for that transaction, then skips the row).
    FOR prior IN
        WITH src AS (SELECT j FROM unnest(v_accepted) AS j),
        ins AS (
            INSERT INTO charges AS c (run_id, account_id, kind, count, unit_price, amount,
                    idempotency_key, payload_hash, created_at_ms, response)
            SELECT p_run[j], p_account[j], p_kind[j], p_count[j], p_price[j], p_amount[j],
                    p_key[j], p_hash[j], p_at[j], p_response[j]
            FROM src ORDER BY j
            ON CONFLICT ON CONSTRAINT charges_account_id_idempotency_key_key DO NOTHING
            RETURNING c.account_id AS a, c.idempotency_key AS k, c.entry_id AS id)
        SELECT src.j, ins.id FROM ins
        JOIN src ON p_account[src.j] = ins.a AND p_key[src.j] = ins.k
    LOOP
        v_outcome[prior.j] := 'charged'; v_entry[prior.j] := prior.id;
        v_amount[prior.j] := p_amount[prior.j];
        v_inserted := v_inserted || prior.j;
    END LOOP;
    -- Accepted but not inserted (raced), and the repeats: answered from the row that stands.
    FOR k IN SELECT x FROM unnest(v_accepted || v_later) AS x LOOP
        CONTINUE WHEN v_outcome[k] IS NOT NULL AND v_outcome[k] <> 'later';
        SELECT c.payload_hash AS h, c.response AS r, c.amount AS a INTO prior
            FROM charges c WHERE c.account_id = p_account[k] AND c.idempotency_key = p_key[k];
        IF NOT FOUND THEN
            -- The first of a repeated key was refused: the repeat is refused alike.
            v_outcome[k] := NULL;
            FOR prior IN
                SELECT u.ord AS j FROM unnest(p_account, p_key) WITH ORDINALITY AS u(a, kk, ord)
                WHERE u.a = p_account[k] AND u.kk = p_key[k] ORDER BY u.ord LIMIT 1
            LOOP
                v_outcome[k] := v_outcome[prior.j]; v_remaining[k] := v_remaining[prior.j];
            END LOOP;
        ELSIF prior.h = p_hash[k] THEN
            v_outcome[k] := 'replayed';
            v_hash[k] := prior.h; v_response[k] := prior.r; v_amount[k] := prior.a;
        ELSE
            v_outcome[k] := 'mismatch';
        END IF;
    END LOOP;
    -- The group's spending, one row write per account and per run.
    UPDATE accounts a SET spent = a.spent + s.total
        FROM (SELECT p_account[j] AS id, sum(p_amount[j]) AS total
              FROM unnest(v_inserted) AS j GROUP BY 1) s
        WHERE a.account_id = s.id;
    UPDATE runs r SET spent = r.spent + s.total
        FROM (SELECT p_run[j] AS id, sum(p_amount[j]) AS total
              FROM unnest(v_inserted) AS j GROUP BY 1) s
        WHERE r.run_id = s.id;
    FOR k IN 1..n LOOP
        i := k - 1; outcome := v_outcome[k]; entry_id := v_entry[k]; amount := v_amount[k];
        remaining := v_remaining[k]; payload_hash := v_hash[k]; response := v_response[k];
        RETURN NEXT;
    END LOOP;
END;
$$;
